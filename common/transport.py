"""Zenoh sessions for every role: one config, typed publishing and validated subscribing.

::

    with Bus.open(TransportConfig(connect=("tcp/127.0.0.1:7447",)), keys, role="learner", process="learner-1") as bus:
        bus.subscribe(keys.all_labels, Decoder(LabelledBatch), on_labels)
        weights = bus.publisher(keys.weights, priority=LOW)
        bus.put(weights, Weights(...))

Sessions connect to a router with multicast scouting off, notice a hung peer
within a lease of a few seconds, and hold a liveliness token on their own
key. Data that must arrive (states, labels, weights) is published with
``CongestionControl.BLOCK``; weights at a lower priority than states. A bus
undeclares its subscribers and closes its session when it leaves the ``with``
block, whatever happened (a process that exits with a live callback
subscriber hangs).
"""
from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import zenoh

from common import wire
from common.keys import Keys
from common.wire import Decoder

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MODES = ("client", "peer", "router")
HIGH, NORMAL, LOW = zenoh.Priority.DATA_HIGH, zenoh.Priority.DATA, zenoh.Priority.DATA_LOW
"""Publishing priorities: urgent states, data, weights."""


class TransportError(RuntimeError):
    """A Zenoh session that cannot be opened as configured; the message says what to change."""


@dataclass(frozen=True)
class TransportConfig:
    """How a process joins the Zenoh network."""

    mode: str = "client"
    """``client`` (connects to a router; the default), ``peer`` or ``router``."""
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    """Endpoints to connect to, such as ``tcp/10.0.0.1:7447``."""
    listen: tuple[str, ...] = ()
    """Endpoints to listen on (a router's, or a peer's)."""
    config_file: str | None = None
    """A Zenoh JSON5 config file for any other setting; the fields above override it."""
    lease_ms: int = 3000
    """Link lease: a peer silent this long is considered gone (ms)."""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"transport: mode {self.mode!r} must be one of {MODES}")
        if self.lease_ms < 500:
            raise ValueError(f"transport: lease_ms {self.lease_ms} is too short; use 500 or more")
        for endpoint in (*self.connect, *self.listen):
            if "/" not in endpoint:
                raise ValueError(f"transport: endpoint {endpoint!r} needs a protocol, for example tcp/127.0.0.1:7447")


def zenoh_config(cfg: TransportConfig) -> zenoh.Config:
    """The Zenoh config for ``cfg``: the file (if any), then mode, endpoints, no multicast, the lease."""
    if cfg.config_file:
        path = Path(cfg.config_file)
        if not path.is_file():
            raise TransportError(f"zenoh config {path}: no such file; pass a Zenoh JSON5 config file")
        try:
            config = zenoh.Config.from_file(str(path))
        except Exception as exc:  # noqa: BLE001 - zenoh raises its own error types
            raise TransportError(f"zenoh config {path}: {exc}") from None
    else:
        config = zenoh.Config()
    config.insert_json5("mode", json.dumps(cfg.mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("transport/link/tx/lease", str(int(cfg.lease_ms)))
    config.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    if cfg.listen:
        config.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    return config


def open_session(cfg: TransportConfig) -> zenoh.Session:
    try:
        return zenoh.open(zenoh_config(cfg))
    except TransportError:
        raise
    except Exception as exc:  # noqa: BLE001
        where = ", ".join(cfg.listen if cfg.mode == "router" else cfg.connect)
        raise TransportError(
            f"cannot open a zenoh {cfg.mode} session on {where} ({exc}); is a router running there "
            "(`labyrinth router`), and is the endpoint free and spelled protocol/host:port?"
        ) from None


def router_config(listen: str) -> TransportConfig:
    """A router listening on ``listen`` (a Python session in router mode is a real Zenoh router)."""
    return TransportConfig(mode="router", connect=(), listen=(listen,))


class Bus:
    """A Zenoh session of one process: typed publishers, validated subscribers, a liveliness token."""

    def __init__(self, session: zenoh.Session, keys: Keys, *, role: str, process: str):
        self.session = session
        self.keys = keys
        self.role = role
        self.process = process
        self._subscribers: list[Any] = []
        self._token = session.liveliness().declare_token(keys.alive(role, process))
        self._lock = threading.Lock()
        self.decoders: list[Decoder] = []

    @classmethod
    def open(cls, cfg: TransportConfig, keys: Keys, *, role: str, process: str) -> "Bus":
        session = open_session(cfg)
        try:
            return cls(session, keys, role=role, process=process)
        except Exception:
            session.close()
            raise

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def publisher(self, key: str, *, priority=NORMAL, block: bool = True) -> zenoh.Publisher:
        congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        return self.session.declare_publisher(key, congestion_control=congestion, priority=priority)

    @staticmethod
    def wait_for_subscribers(publisher: zenoh.Publisher, stop: threading.Event | None = None, *,
                             what: str = "a subscriber", log_every_s: float = 10.0,
                             give_up: Callable[[], bool] | None = None) -> bool:
        """Block until ``publisher`` has a matching subscriber (Zenoh keeps nothing for absent ones).

        False if ``stop`` was set, or ``give_up()`` returned True, first. Logs every ``log_every_s`` while it waits.
        """
        start = last = time.monotonic()
        while not publisher.matching_status.matching:
            if (stop is not None and stop.is_set()) or (give_up is not None and give_up()):
                return False
            now = time.monotonic()
            if now - last >= log_every_s:
                log.warning("waiting %.0f s for %s on %s", now - start, what, publisher.key_expr)
                last = now
            time.sleep(0.02)
        return True

    def put(self, publisher: zenoh.Publisher, message: Any) -> int:
        """Publish ``message`` on ``publisher``; the payload's size in bytes."""
        payload = wire.encode(message)
        publisher.put(payload)
        return len(payload)

    def subscribe(self, key: str, decoder: Decoder, on_message: Callable[[Any], None]) -> None:
        """Call ``on_message`` with every valid message on ``key`` (invalid ones are counted by ``decoder``)."""
        self.decoders.append(decoder)

        def callback(sample: zenoh.Sample) -> None:
            message = decoder.decode(sample.payload.to_bytes(), str(sample.key_expr))
            if message is None:
                return
            try:
                on_message(message)
            except Exception:  # noqa: BLE001 - a handler bug must not kill Zenoh's thread silently
                log.exception("%s: handler for %s failed", self.process, sample.key_expr)

        self._subscribers.append(self.session.declare_subscriber(key, callback))

    def serve(self, key: str, reply: Callable[[], bytes | None]) -> None:
        """Answer queries on ``key`` with ``reply()`` (no answer when it returns None)."""
        def callback(query: zenoh.Query) -> None:
            payload = reply()
            if payload is not None:
                query.reply(key, payload)

        self._subscribers.append(self.session.declare_queryable(key, callback))

    def query(self, key: str, decoder: Decoder, timeout_s: float = 2.0) -> Any | None:
        """The first valid reply to a query on ``key``, or None."""
        for reply in self.session.get(key, timeout=timeout_s):
            if reply.ok is not None:
                message = decoder.decode(reply.ok.payload.to_bytes(), key)
                if message is not None:
                    return message
        return None

    @property
    def rejected(self) -> int:
        """Payloads rejected by every subscriber of this bus."""
        return sum(d.rejected_total for d in self.decoders)

    def close(self) -> None:
        with self._lock:
            for entity in self._subscribers:
                try:
                    entity.undeclare()
                except Exception:  # noqa: BLE001 - closing anyway
                    pass
            self._subscribers.clear()
            try:
                self._token.undeclare()
            except Exception:  # noqa: BLE001
                pass
            if not self.session.is_closed():
                self.session.close()
