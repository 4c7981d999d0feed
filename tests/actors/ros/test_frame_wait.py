"""The poll a real-time step waits in for its frame: it sees the counter move, gives up at its deadline, and
holds no GIL while it waits (Zenoh's thread must deliver the frame meanwhile)."""
from __future__ import annotations

import threading
import time

import pytest

from actors.ros.frame_wait import FrameCounter
from common import native

KINDS = [pytest.param(True, id="c", marks=pytest.mark.skipif(native.compiler() is None, reason="no C compiler")),
         pytest.param(False, id="naps")]


@pytest.mark.parametrize("compiled", KINDS)
def test_the_poll_returns_when_another_thread_moves_the_counter(compiled):
    """The thread that moves it runs Python (as Zenoh's callback does): it needs the GIL, which the poll must not
    hold while it waits (a poll that held it would wait out its 10 s and see nothing)."""
    counter = FrameCounter(compiled=compiled)
    assert counter.spins == compiled
    counter.set(7)
    assert counter.poll(6, time.monotonic() + 10.0) == 7  # already moved: at once
    setter = threading.Timer(0.05, counter.set, args=(8,))
    setter.start()
    try:
        assert counter.poll(7, time.monotonic() + 10.0) == 8
    finally:
        setter.join()


@pytest.mark.parametrize("compiled", KINDS)
def test_the_poll_gives_up_at_its_deadline(compiled):
    counter = FrameCounter(compiled=compiled)
    deadline = time.monotonic() + 0.05
    assert counter.poll(0, deadline) == 0
    assert time.monotonic() >= deadline
