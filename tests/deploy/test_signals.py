"""One signal handling for every command: the first SIGTERM or SIGINT asks to stop in order, a second
(of the kinds named) stops at once."""
from __future__ import annotations

import os
import signal

import pytest

from deploy import net


def _restore(handlers):
    for sig, handler in handlers.items():
        signal.signal(sig, handler)


def test_the_first_signal_asks_once_and_a_second_ctrl_c_stops_at_once():
    asked = []
    handlers = net.on_signals(asked.append)
    try:
        os.kill(os.getpid(), signal.SIGTERM)
        os.kill(os.getpid(), signal.SIGTERM)  # not in again_raises: asked already, nothing more
        assert asked == ["SIGTERM"]
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    finally:
        _restore(handlers)


def test_a_second_sigterm_stops_at_once_where_asked():
    asked = []
    handlers = net.on_signals(asked.append, again_raises=(signal.SIGINT, signal.SIGTERM))
    try:
        os.kill(os.getpid(), signal.SIGINT)
        assert asked == ["SIGINT"]
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGTERM)
    finally:
        _restore(handlers)
