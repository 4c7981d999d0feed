"""Which batch numbers of each rig have come, for receivers that must take each batch once.

Batches may arrive late or out of order (an urgent batch overtakes the others; a recovering subscriber
fetches what it missed), and now and then twice. A receiver asks :meth:`BatchNumbers.first` for each one: True the
first time, False for a repeat. The numbers below the highest that have not come are ``missing``.

It keeps the highest number plus the missing ones, not every number seen, and at most ``MAX_MISSING`` of
those per rig: a jump further than that (a rig restarted with a new numbering, or a hostile payload) counts
the numbers it skips as missing without remembering each, so memory stays bounded whatever the numbers are.
"""
from __future__ import annotations

MAX_MISSING = 10_000
"""Missing numbers remembered per rig (a batch is 8 states: far more than any actor keeps outstanding)."""


class BatchNumbers:
    """The batch numbers received, per rig."""

    def __init__(self) -> None:
        self._next: dict[str, int] = {}
        """Per rig, the number after the highest one received."""
        self._missing: dict[str, set[int]] = {}
        """Per rig, numbers below that not received yet (the newest MAX_MISSING of them)."""
        self._forgotten = 0
        """Missing numbers beyond MAX_MISSING: counted, not remembered (one of them that comes counts as a repeat)."""

    def first(self, rig: str, seq: int) -> bool:
        """Record ``seq`` of ``rig``; True the first time it comes, False when it came before."""
        nxt = self._next.get(rig, 0)
        missing = self._missing.setdefault(rig, set())
        if seq < nxt:
            if seq not in missing:
                return False
            missing.discard(seq)
            return True
        skipped_from = max(nxt, seq - MAX_MISSING)
        self._forgotten += skipped_from - nxt
        missing.update(range(skipped_from, seq))
        if len(missing) > MAX_MISSING:  # the oldest go
            kept = sorted(missing)[-MAX_MISSING:]
            self._forgotten += len(missing) - MAX_MISSING
            missing.intersection_update(kept)
        self._next[rig] = seq + 1
        return True

    def missing_of(self, rig: str) -> list[int]:
        """The numbers of ``rig`` below its highest received that have not come (those remembered), in order."""
        return sorted(self._missing.get(rig, ()))

    @property
    def rigs(self) -> list[str]:
        """The rigs a number has come from."""
        return list(self._next)

    @property
    def missing(self) -> int:
        """Numbers below the highest received, over every rig, that have not come."""
        return sum(len(s) for s in self._missing.values()) + self._forgotten
