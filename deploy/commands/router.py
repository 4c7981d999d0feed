"""``labyrinth router``: a Zenoh router for the roles to meet at.

A Python session opened in router mode is a real Zenoh router (no zenohd
needed). It runs until Ctrl-C or SIGTERM.
"""
from __future__ import annotations

import argparse
import sys
import threading

from common.transport import DEFAULT_ENDPOINT, TransportConfig, open_session
from deploy import net
from deploy.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("router", help="run a Zenoh router", description=__doc__)
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help=f"endpoint to listen on, repeatable (default: {DEFAULT_ENDPOINT}; tcp/0.0.0.0:7447 for a cluster)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="another router to connect to, repeatable")
    p.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config file for any other setting")
    p.add_argument("--lease-ms", type=int, default=3000, metavar="MS", help="link lease (default: 3000)")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    try:
        cfg = TransportConfig(mode="router", connect=tuple(args.connect or ()), listen=tuple(args.listen or (DEFAULT_ENDPOINT,)),
                              config_file=args.zenoh_config, lease_ms=args.lease_ms)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    stop = threading.Event()
    net.stop_on_signals(stop)
    session = open_session(cfg)
    try:
        print(f"labyrinth router: listening on {', '.join(cfg.listen)} (zenoh id {session.zid()})", flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    print("labyrinth router: stopped", file=sys.stderr)
    return 0
