"""Buses for the services' tests: in-process (common.wire.loopback, the default) or Zenoh sessions on a router on
loopback TCP (for the test of each service that checks the real transport)."""
from __future__ import annotations

from common.wire.bus import MessageBus
from common.wire.keys import Keys
from common.wire.loopback import Loopback
from common.wire.transport import Bus, TransportConfig, open_session, router_config
from deploy.net import free_port

KINDS = ("loopback", "zenoh")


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

