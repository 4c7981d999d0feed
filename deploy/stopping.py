"""How every ``labyrinth`` command stops on a signal: SIGTERM and SIGHUP unwind it as Ctrl-C does.

Python's own default ends a process at once on SIGTERM or SIGHUP, without
running a ``finally`` or leaving a ``with`` block: a command driving a board
(``eval --rig ros``, ``bench rig``) would die with the servos turning at
their last speed. :func:`unwinding` (which ``deploy/cli.py`` wraps around
every command) makes both raise :class:`Terminated`, a KeyboardInterrupt,
so that the stack unwinds and ``RosRig.close`` sends zero velocity, as on
Ctrl-C, an error or the end of a run. A command that stops in order on a
signal (``actor``, ``dagger``, ``record`` ...: :func:`deploy.net.on_signals`)
replaces these handlers while it runs.
"""
from __future__ import annotations

import contextlib
import signal
from typing import Iterator

UNWOUND = (signal.SIGTERM, signal.SIGHUP)
"""The signals whose default would end the process without unwinding it."""


class Terminated(KeyboardInterrupt):
    """A SIGTERM or SIGHUP, raised where the main thread was, so that the command unwinds."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.name = signal.Signals(signum).name


def _raise(signum, frame) -> None:  # noqa: ARG001
    raise Terminated(signum)


@contextlib.contextmanager
def unwinding() -> Iterator[None]:
    """While inside, SIGTERM and SIGHUP raise :class:`Terminated` in the main thread; then the handlers of
    before are back."""
    previous = {sig: signal.signal(sig, _raise) for sig in UNWOUND}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
