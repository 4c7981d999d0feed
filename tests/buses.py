"""Buses for the services' tests: in-process (common.loopback, the default) or Zenoh sessions on a router on
loopback TCP (for the test of each service that checks the real transport)."""
from __future__ import annotations

import threading
import time
from typing import Callable

from common.bus import MessageBus
from common.keys import Keys
from common.loopback import Loopback
from common.transport import Bus, TransportConfig, open_session, router_config
from deploy.net import free_port

KINDS = ("loopback", "zenoh")
WAIT_S = 20.0


class Network:
    """Buses that reach each other; closing the network closes every bus opened on it, then the router."""

    def __init__(self, kind: str = "loopback"):
        if kind not in KINDS:
            raise ValueError(f"network kind {kind!r} must be one of {KINDS}")
        self.kind = kind
        self._buses: list[MessageBus] = []
        if kind == "loopback":
            self._loopback = Loopback()
        else:
            self.endpoint = f"tcp/127.0.0.1:{free_port()}"
            self._router = open_session(router_config(self.endpoint))

    def bus(self, keys: Keys, *, role: str, process: str) -> MessageBus:
        """A bus of ``process`` (of ``role``) on this network."""
        if self.kind == "loopback":
            bus = self._loopback.bus(keys, role=role, process=process)
        else:
            bus = Bus.open(TransportConfig(connect=(self.endpoint,)), keys, role=role, process=process)
        self._buses.append(bus)
        return bus

    def close(self) -> None:
        for bus in reversed(self._buses):
            bus.close()
        if self.kind == "zenoh":
            self._router.close()

    def __enter__(self) -> "Network":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def wait_until(condition: Callable[[], bool], what: str, *, timeout_s: float = WAIT_S,
               changed: threading.Condition | None = None) -> None:
    """Return once ``condition()`` holds (notified on ``changed``, else checked every 10 ms); fail after
    ``timeout_s`` saying ``what`` was awaited."""
    if changed is not None:
        with changed:
            assert changed.wait_for(condition, timeout_s), f"waited {timeout_s} s for {what}"
        return
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"waited {timeout_s} s for {what}"
        time.sleep(0.01)
