"""``labyrinth router``: a Zenoh router for the roles to meet at.

A Python session opened in router mode is a real Zenoh router (no zenohd
needed). It runs until Ctrl-C or SIGTERM.

On loopback (the default) it admits anyone, as before. Off loopback it
admits only its roles: it listens on ``tls/`` with the certificates of
``labyrinth certs`` (``--certs DIR``), refuses a session without a
certificate of the cluster's CA, and lets only the learner publish weights,
only the labeller service labels and only the actor states
(:mod:`common.wire.access`; ``--acl FILE`` for other rules). Where TLS cannot
be had, ``--passwords`` admits by user name and password from the same
folder instead, on ``tcp/`` (every session then needs ``--passwords``). It
will not listen off loopback without either unless told ``--insecure``.
"""
from __future__ import annotations

import argparse
import ipaddress
import json
import sys
import threading
from dataclasses import replace
from pathlib import Path

from common.wire.access import roles_acl
from common.wire.transport import CERTS_ENV, DEFAULT_ENDPOINT, SECURE_PROTOCOLS, TransportConfig, open_session
from deploy import net, options, supervision
from deploy.errors import UsageError
from deploy.roles import RouterOptions


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("router", help="run a Zenoh router", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help=f"endpoint to listen on, repeatable (default: {DEFAULT_ENDPOINT}; tls/0.0.0.0:7447 with "
                        "--certs for a cluster)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="another router to connect to, repeatable")
    p.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config file for any other setting")
    supervision.add_flag(p)
    p.add_argument("--lease-ms", type=int, default=3000, metavar="MS", help="link lease (default: 3000)")
    net.add_certs(p, identity="router")
    p.add_argument("--acl", metavar="FILE",
                   help="Zenoh access_control section (JSON5) to enforce instead of the roles' "
                        "(default over tls/: only the learner publishes weights, the labeller labels, the actor states)")
    p.add_argument("--insecure", action="store_true",
                   help="listen off loopback without TLS or access control (anyone who reaches the port joins)")
    options.add_settings(p, RouterOptions)
    p.set_defaults(handler=lambda args: main(options.handed(p, args) or RouterOptions.from_args(args)))


def is_loopback(endpoint: str) -> bool:
    """Whether ``endpoint`` (protocol/host:port, maybe with ?config or #metadata) listens on loopback only."""
    address = endpoint.split("/", 1)[-1].split("?", 1)[0].split("#", 1)[0]
    host = address.rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name, or a unix socket path: reachable from elsewhere as far as we know


def access_control(acl: str | None, cfg: TransportConfig) -> str | None:
    """The ACL to enforce: ``acl``'s file, else the roles' where identities are proven (TLS, passwords), else none."""
    if acl:
        path = Path(acl)
        if not path.is_file():
            raise UsageError(f"router: --acl {path}: no such file; pass Zenoh's access_control section as JSON5")
        return path.read_text()
    return json.dumps(roles_acl()) if cfg.secure or cfg.passwords else None


def check_exposure(cfg: TransportConfig, *, insecure: bool) -> None:
    """Refuse to listen off loopback without TLS (or passwords) and the certificates, unless ``insecure``."""
    if insecure:
        return
    for endpoint in cfg.listen:
        if is_loopback(endpoint):
            continue
        protocol, address = endpoint.split("/", 1)
        if protocol not in SECURE_PROTOCOLS and not cfg.passwords:
            raise UsageError(
                f"router: {endpoint} listens off loopback without authentication: anyone who reaches it could join "
                "and publish weights. Make the cluster's certificates (`labyrinth certs --out certs --host "
                f"THIS_HOST`) and listen on tls/{address} --certs certs (or, where TLS cannot be had, {endpoint} "
                "--certs certs --passwords), or pass --insecure on a network you trust")
        if not cfg.certs:
            raise UsageError(
                f"router: {endpoint} needs the cluster's certificates: make them with `labyrinth certs --out certs "
                f"--host THIS_HOST` and pass --certs certs (or set {CERTS_ENV}=certs)")


def main(o: RouterOptions) -> int:
    cfg = o.transport
    check_exposure(cfg, insecure=o.insecure)
    cfg = replace(cfg, access_control=access_control(o.acl, cfg))
    stop = threading.Event()
    net.stop_on_signals(stop)
    session = open_session(cfg)
    try:
        secured = f"mutual TLS with {cfg.certs}, " if cfg.secure else ""
        secured += f"user/password from {cfg.certs} (not encrypted), " if cfg.passwords else ""
        rules = "access control: " + ((o.acl or "the roles'") if cfg.access_control else "none")
        print(f"labyrinth router: listening on {', '.join(cfg.listen)} ({secured}{rules}; zenoh id {session.zid()})",
              flush=True)
        with supervision.watch(session, o.supervisor, stop):
            while not stop.wait(0.5):
                pass
    finally:
        session.close()
    print("labyrinth router: stopped", file=sys.stderr)
    return 0
