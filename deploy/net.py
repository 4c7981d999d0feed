"""Flags every networked command shares (transport, run id), defined once, and process plumbing."""
from __future__ import annotations

import argparse
import os
import re
import signal
import socket
import threading
import time
import uuid
from typing import Callable

from common.wire.access import IDENTITIES
from common.wire.keys import check_name
from common.wire.seal import RUN_KEY_ENV, RUN_KEY_FILE, RunKeyError, RunSeal
from common.wire.transport import CERTS_ENV, DEFAULT_ENDPOINT, PASSWORDS_ENV, TransportConfig
from deploy.errors import UsageError

SWITCH_INTERVAL_S = 0.0005
"""The GIL switch interval of a process that drives a rig: new weights are decoded on Zenoh's thread, and a short
interval keeps the control loop from waiting behind it for long (Python's default is 5 ms)."""
COMMAND_IDENTITY = {"monitor": "monitor", "record": "monitor", "replay": "monitor", "fake-rig": "rig"}
"""The certificate a command without a role shows by default (the roles show their role's)."""


def add_transport(parser: argparse.ArgumentParser, *, default_connect: str | None = DEFAULT_ENDPOINT) -> None:
    group = parser.add_argument_group("zenoh transport")
    group.add_argument("--connect", action="append", metavar="ENDPOINT",
                       help=f"router endpoint to connect to, repeatable (default: {default_connect}; "
                            "tls/HOST:7447 for a cluster's router)")
    group.add_argument("--listen", action="append", metavar="ENDPOINT", help="endpoint to listen on, repeatable")
    group.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config file for any other setting")
    group.add_argument("--lease-ms", type=int, default=3000, metavar="MS",
                       help="a peer silent this long counts as gone (default: 3000)")
    group.add_argument("--run-key", metavar="FILE",
                       help=f"the run's key (RUN_DIR/{RUN_KEY_FILE}, made by labyrinth dagger): seal what this process "
                            f"sends and take only what the run's processes sealed (default: ${RUN_KEY_ENV}; none: plain "
                            "payloads, as in a run of hand-started roles)")
    add_certs(parser, group, identity=COMMAND_IDENTITY.get(parser.prog.split()[-1]))


def add_certs(parser: argparse.ArgumentParser, group=None, *, identity: str | None = None) -> None:
    """``--certs DIR``, ``--identity NAME`` and ``--passwords``: how a session proves who it is."""
    group = group or parser.add_argument_group("zenoh authentication")
    group.add_argument("--certs", metavar="DIR",
                       help=f"the cluster's certificates (`labyrinth certs`), for tls/ endpoints (default: ${CERTS_ENV})")
    group.add_argument("--identity", choices=tuple(IDENTITIES), default=identity,
                       help=f"whose certificate to show (default: {identity or 'the role'})")
    group.add_argument("--passwords", action="store_true",
                       help="where TLS cannot be had: prove the identity by its password from --certs DIR instead, "
                            f"as the router does (default: ${PASSWORDS_ENV}=1)")


def auth_fields(args: argparse.Namespace) -> dict:
    """The flags given for ``--certs`` and ``--passwords``; left out, the environment's defaults hold."""
    return {**({"certs": args.certs} if args.certs else {}), **({"passwords": True} if args.passwords else {})}


def transport_config(args: argparse.Namespace, *, mode: str = "client") -> TransportConfig:
    key = getattr(args, "run_key", None)
    try:
        cfg = TransportConfig(mode=mode, connect=tuple(args.connect or (DEFAULT_ENDPOINT,)), listen=tuple(args.listen or ()),
                              config_file=args.zenoh_config, lease_ms=args.lease_ms, identity=args.identity,
                              **auth_fields(args), **({"run_key": key} if key else {}))
        if cfg.run_key:
            RunSeal.load(cfg.run_key)  # a key that cannot be read is refused before anything starts
        return cfg
    except (ValueError, RunKeyError) as exc:
        raise UsageError(str(exc)) from None


def add_run(parser: argparse.ArgumentParser, *, required: bool = True) -> None:
    parser.add_argument("--run-id", required=required, metavar="ID",
                        help="the run's id: every key of the run lives under labyrinth/ID/")


def run_id(value: str | None) -> str:
    """``value`` checked, or a fresh id from the time and a random suffix."""
    if value is None:
        return time.strftime("%Y%m%d-%H%M%S-") + uuid.uuid4().hex[:6]
    try:
        return check_name(value, "run id")
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def required_run_id(value: str | None) -> str:
    """``value`` checked, for a role that joins a run: it must be given (``--run-id``, or a launcher's
    ``--settings`` file, which holds it)."""
    if value is None:
        raise UsageError("--run-id ID is required: the id of the run to join (labyrinth dagger prints it), unless a "
                         "launcher hands this process its settings file (--settings FILE)")
    return run_id(value)


def process_name(role: str, given: str | None = None) -> str:
    """A unique process name: ``given`` (checked) or role-host-pid."""
    if given:
        try:
            return check_name(given, "process name")
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    host = re.sub(r"[^A-Za-z0-9_-]", "-", socket.gethostname())[:24] or "host"
    return f"{role}-{host}-{os.getpid()}"


def on_signals(first: Callable[[str], None], *, again_raises: tuple[int, ...] = (signal.SIGINT,)) -> dict:
    """SIGTERM, SIGINT and SIGHUP (a closed terminal, or a supervisor's) call ``first`` with the signal's name
    once; a later signal of ``again_raises`` raises KeyboardInterrupt (stop at once). Returns the handlers it
    replaced, to restore."""
    seen = []

    def handler(signum, frame):  # noqa: ARG001
        if seen and signum in again_raises:
            raise KeyboardInterrupt
        if not seen:
            seen.append(signum)
            first(signal.Signals(signum).name)

    return {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)}


def stop_on_signals(event: threading.Event) -> None:
    """SIGTERM (and SIGINT, SIGHUP) set ``event``: the process finishes what is in flight and reports; a second
    Ctrl-C stops it at once."""
    on_signals(lambda name: event.set())


def carried_counters(run_dir: str | os.PathLike | None, lineage: str, *, restarted: bool) -> "Path | None":
    """Where a role keeps its counters across restarts (RUN_DIR/counters/LINEAGE.json; common.wire.metrics.Reporter), or
    None without a run directory. A first start (not ``restarted``) begins from zero: what an earlier run left
    there goes."""
    from pathlib import Path

    if run_dir is None:
        return None
    path = Path(run_dir) / "counters" / f"{lineage}.json"
    if not restarted:
        path.unlink(missing_ok=True)
    return path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
