"""A fixed-period clock for loops that step in real time: the simulated rig's actor and the fake CyberRunner.

Each tick is due one period after the last. A tick that comes late is not made up for: the count
starts again from now, so a loop held up (a garbage collection, a loaded machine) never runs a burst of
steps to catch up, which on a rig would be a burst of commands.
"""
from __future__ import annotations

import time
from typing import Callable


class Pacer:
    """Deadlines one ``period_s`` apart (``clock``: seconds, monotonic)."""

    def __init__(self, period_s: float, clock: Callable[[], float] = time.monotonic):
        if not period_s > 0:
            raise ValueError(f"pacer: period must be positive, got {period_s!r}")
        self.period_s, self.clock = float(period_s), clock
        self.due = clock()
        self.late = 0
        """Ticks that came after their deadline (each restarted the count)."""

    def next(self) -> float | None:
        """The next tick's deadline to wait for, or None when it has already passed (then the count restarts now)."""
        self.due += self.period_s
        now = self.clock()
        if self.due > now:
            return self.due
        self.due, self.late = now, self.late + 1
        return None

    def wait(self) -> None:
        """Sleep until the next tick (at once when it is late)."""
        due = self.next()
        if due is not None:
            time.sleep(max(0.0, due - self.clock()))
