"""A role stops when the process that started it is gone.

``labyrinth dagger`` starts every role with ``--supervisor KEY``, its own
liveliness token's key. Each role watches that token; when it goes (the
supervisor exited, was killed, or its router with it) the role stops in order,
as on SIGTERM, instead of running on with nobody to stop it. A supervisor
that is not alive within ``grace_s`` of the role's start counts as gone, and
so does one whose token has been gone for ``lost_s``: a token also goes while
the router restarts, and comes back when the sessions reconnect (about 2 s).

::

    with supervision.watch(bus.session, args.supervisor, worker.stopping):
        worker.run()
"""
from __future__ import annotations

import argparse
import contextlib
import logging
import threading
from typing import Callable, Iterator

import zenoh

log = logging.getLogger(__name__)

GRACE_S = 10.0
"""How long a role waits to see its supervisor alive before it counts it as gone."""
LOST_S = 8.0
"""How long a supervisor's token may be gone (a router restarting) before the role counts it as gone."""


def live(session: zenoh.Session, key: str, *, timeout_s: float = 2.0) -> list[str]:
    """The liveliness tokens alive on ``key`` (a key expression) now, as the router knows them."""
    found = []
    for reply in session.liveliness().get(key, timeout=timeout_s):
        if reply.ok is not None:
            found.append(str(reply.ok.key_expr))
    return sorted(found)


def add_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--supervisor", metavar="KEY",
                        help="liveliness key of the process that started this one (labyrinth dagger sets it): when "
                             "that process is gone, this one stops")


@contextlib.contextmanager
def watch(session: zenoh.Session, key: str | None, stop: threading.Event, *, grace_s: float = GRACE_S,
          lost_s: float = LOST_S, on_gone: Callable[[], None] | None = None) -> Iterator[None]:
    """While in the block, set ``stop`` (and call ``on_gone``) when the token on ``key`` goes; nothing if ``key`` is None."""
    if key is None:
        yield
        return
    seen = threading.Event()
    lock = threading.Lock()
    lost: list[threading.Timer] = []

    def gone(why: str) -> None:
        if stop.is_set():
            return
        log.error("supervisor %s %s: stopping", key, why)
        if on_gone is not None:
            on_gone()
        stop.set()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            for pending in lost:
                pending.cancel()
            lost.clear()
            if sample.kind == zenoh.SampleKind.PUT:
                seen.set()
                return
            pending = threading.Timer(lost_s, gone, args=(f"gone for {lost_s:.0f} s",))
            pending.daemon = True
            lost.append(pending)
            pending.start()

    subscriber = session.liveliness().declare_subscriber(key, on_sample, history=True)
    timer = threading.Timer(grace_s, lambda: None if seen.is_set() else gone(f"not alive after {grace_s:.0f} s"))
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
        with lock:
            for pending in lost:
                pending.cancel()
        try:
            subscriber.undeclare()  # a live callback subscriber at exit would hang the process
        except Exception:  # noqa: BLE001 - the session is closing anyway
            pass
