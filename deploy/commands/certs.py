"""``labyrinth certs``: the certificates a cluster's router and roles authenticate each other with.

Writes a CA and one certificate and key per identity into ``--out``, and a
password per identity with the router's ``passwords.txt`` for where TLS
cannot be had (:mod:`deploy.certs` says what each holds). Give every
address the roles connect to the router by as ``--host``. Then copy
``ca.pem`` and a role's ``IDENTITY.pem`` and ``IDENTITY.key`` (or its
``IDENTITY.password``) to each machine that runs it, and start the router
and the roles with ``--certs DIR`` (or ``LABYRINTH_CERTS=DIR``) on ``tls/``
endpoints (or with ``--passwords`` on ``tcp/``).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from common.wire.access import IDENTITIES
from deploy.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("certs", help="make the TLS certificates of a cluster (a CA and one per role)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, metavar="DIR", help="folder to write ca.pem, IDENTITY.pem and IDENTITY.key")
    p.add_argument("--host", action="append", default=[], metavar="HOST",
                   help="an address (IP or name) the roles reach the router by, repeatable "
                        "(localhost and 127.0.0.1 are always in)")
    p.add_argument("--days", type=int, default=365, metavar="N", help="days the certificates are valid (default: 365)")
    p.add_argument("--force", action="store_true", help="replace the certificates already in DIR")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from deploy import certs  # the cryptography package, loaded only here

    out = Path(args.out)
    try:
        certs.make(out, hosts=tuple(args.host), days=args.days, force=args.force)
    except certs.CertsError as exc:
        raise UsageError(str(exc)) from None
    hosts = ", ".join(dict.fromkeys((*certs.LOCAL_HOSTS, *args.host)))
    print(f"labyrinth certs: {out}/ca.pem and a certificate and key for each of {', '.join(IDENTITIES)}, "
          f"valid {args.days} days; the router's for {hosts}.")
    print(f"Router: labyrinth router --listen tls/0.0.0.0:7447 --certs {out}")
    print(f"Roles:  --connect tls/HOST:7447 --certs {out} (copy ca.pem, IDENTITY.pem and IDENTITY.key there)")
    return 0
