"""Python's full garbage collections kept out of the camera's frames.

A full (generation 2) collection walks every object the interpreter tracks; in an actor with torch,
numpy and Zenoh loaded it took up to 81 ms (three in 150 s of ``labyrinth bench rig`` on brio,
2026-12-23). The loop stands still meanwhile, and so do the Zenoh callbacks that timestamp each
state's arrival (they wait on the same interpreter): four frames at 55 Hz. The young generations
take under 4 ms and run as usual.

So a physical rig holds full collections off while an episode runs, and makes its own at each reset,
with the motors stopped and the ball settling: it collects everything, then freezes what survives
(``gc.freeze``: later collections skip it). An episode's cyclic garbage waits for the next reset;
objects without cycles are freed at once as always. Closing the rig gives the interpreter its
settings back.
"""
from __future__ import annotations

import gc

HELD_OFF = 1 << 30
"""The full generation's threshold while held off: young collections before a full one, never reached."""


class QuietCollector:
    """Full collections between episodes only; ``release`` restores the interpreter's own settings."""

    def __init__(self) -> None:
        self._saved: tuple[int, int, int] | None = None
        self.collections = 0
        """Full collections made between episodes."""

    def between_episodes(self) -> None:
        """Collect and freeze now (the motors are stopped), then hold full collections off until the next call."""
        if self._saved is None:
            self._saved = gc.get_threshold()
        gc.collect()
        gc.freeze()
        self.collections += 1
        young, middle, _ = self._saved
        gc.set_threshold(young, middle, HELD_OFF)

    def release(self) -> None:
        if self._saved is None:
            return
        gc.set_threshold(*self._saved)
        gc.unfreeze()
        self._saved = None
