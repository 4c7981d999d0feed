"""Waiting in tests on what is awaited, not for a time: a condition checked until it holds or a deadline passes."""
from __future__ import annotations

import threading
import time
from typing import Callable

WAIT_S = 20.0


def wait_until(condition: Callable[[], bool], what: str, *, timeout_s: float = WAIT_S, every_s: float = 0.01,
               changed: threading.Condition | None = None) -> None:
    """Return once ``condition()`` holds (notified on ``changed``, else checked every ``every_s``); fail after
    ``timeout_s`` saying ``what`` was awaited."""
    if changed is not None:
        with changed:
            assert changed.wait_for(condition, timeout_s), f"waited {timeout_s} s for {what}"
        return
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"waited {timeout_s} s for {what}"
        time.sleep(every_s)
