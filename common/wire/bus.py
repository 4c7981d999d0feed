"""The bus a role's service talks through: typed messages on named keys, and nothing about how they travel.

A service (the rig actor, the labeller, the learner, the evaluator) takes a
:class:`MessageBus` and never opens a session itself, as Acme's actors take a
variable client: :class:`common.wire.transport.Bus` carries it over Zenoh between
processes and machines, :class:`common.wire.loopback.LoopbackBus` inside one
process (the services' tests). A service's loop::

    publisher = bus.publisher(bus.keys.labels(rig), priority=HIGH, recover=True)
    bus.subscribe(bus.keys.all_states, Decoder(StateBatch), on_states, recover=True)   # on the bus's thread
    latest = bus.query(bus.keys.weights_latest, Decoder(Weights))                      # None if nobody answers
    if bus.wait_for_subscribers(publisher, stopping, what="the learner"):
        bus.put(publisher, labels)

Both implementations encode with :func:`common.wire.encode` and decode every
payload with the subscription's :class:`common.wire.Decoder`, which rejects
and counts what is malformed; a handler runs on the bus's own thread, so one
that blocks holds back that bus's later deliveries.
"""
from __future__ import annotations

import enum
import logging
import threading
import time
from typing import Any, Callable, Protocol, runtime_checkable

from common.wire.keys import Keys
from common.wire import Decoder

log = logging.getLogger(__name__)


class Priority(enum.Enum):
    """How urgent a publisher's messages are (on Zenoh: its data priorities)."""

    HIGH = "high"
    NORMAL = "normal"
    LOW = "low"


HIGH, NORMAL, LOW = Priority.HIGH, Priority.NORMAL, Priority.LOW
"""Publishing priorities: urgent states and labels, data, weights."""


RECOVER_SAMPLES = 256
"""Samples a recovering publisher keeps by default, per key, for late or lossy subscribers (state batches of a
few kB: the actor's bound on states outstanding, in batches, four times over; a restarted labeller service
labels what they hold again, so more costs labels). The labeller keeps more labels (labeler.service)."""

@runtime_checkable
class MatchingStatus(Protocol):
    """Whether a publisher has a subscriber."""

    matching: bool


@runtime_checkable
class Publisher(Protocol):
    """A declared publisher on one key, from :meth:`MessageBus.publisher`."""

    @property
    def key_expr(self) -> object:
        """Its key (``str()`` of it is the key expression)."""

    @property
    def matching_status(self) -> MatchingStatus:
        """Whether some subscriber's key matches its key now."""

    def put(self, payload: bytes) -> None:
        """Send an encoded payload (a service puts messages through :meth:`MessageBus.put`, or forwards bytes)."""


@runtime_checkable
class MessageBus(Protocol):
    """One process's access to the run's keys (see the module docstring for the loop that uses it)."""

    keys: Keys
    """The run's key expressions."""
    role: str
    """The role of the process (actor, labeler, learner, evaluator, ...)."""
    process: str
    """The process's unique name."""

    def publisher(self, key: str, *, priority: Priority = NORMAL, block: bool = True,
                  recover: bool = False, cache: int | None = None) -> Publisher:
        """A publisher on ``key``; ``recover`` keeps its last ``cache`` payloads for subscribers that join late."""

    def put(self, publisher: Publisher, message: Any) -> int:
        """Encode a message of :mod:`common.wire.messages` and send it; the payload's size in bytes."""

    def wait_for_subscribers(self, publisher: Publisher, stop: threading.Event | None = None, *,
                             what: str = "a subscriber", log_every_s: float = 10.0,
                             give_up: Callable[[], bool] | None = None) -> bool:
        """Block until ``publisher`` has a subscriber; False if ``stop`` was set or ``give_up()`` came first."""

    def subscribe(self, key: str, decoder: Decoder, on_message: Callable[..., None], *, recover: bool = False,
                  with_payload: bool = False) -> None:
        """Call ``on_message(message)`` (``(message, payload)`` with ``with_payload``) for each valid message."""

    def serve(self, key: str, reply: Callable[[], bytes | None]) -> None:
        """Answer queries on ``key`` with the payload ``reply()`` returns (none when it returns None)."""

    def query(self, key: str, decoder: Decoder, timeout_s: float = 2.0) -> Any | None:
        """The first valid answer to a query on ``key`` within ``timeout_s``, or None."""

    @property
    def rejected(self) -> int:
        """Payloads the decoders of this bus's subscriptions rejected."""

    def close(self) -> None:
        """Stop every delivery and release what the bus declared."""


def wait_for_match(publisher: Publisher, stop: threading.Event | None = None, *, what: str = "a subscriber",
                   log_every_s: float = 10.0, give_up: Callable[[], bool] | None = None) -> bool:
    """:meth:`MessageBus.wait_for_subscribers` for any publisher whose matching status can be read.

    Polls every 20 ms (the status holds no event to wait on); logs every ``log_every_s`` while it waits.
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
