"""An in-process :class:`common.wire.bus.MessageBus`: the buses of one :class:`Loopback` reach each other, no sockets.

::

    net = Loopback()
    with net.bus(keys, role="learner", process="learner-t") as learner, net.bus(keys, role="labeler", process="l") as labeller:
        service = LearnerService(learner, ...)          # the service cannot tell it from Zenoh's
        labeller.put(labeller.publisher(keys.labels("rig-0")), LabelledBatch(...))

What it keeps of Zenoh, so that a service's tests over it test the service:

* **The wire**: a message is encoded by :func:`common.wire.encode` and each
  subscription decodes the bytes with its own :class:`common.wire.Decoder`,
  so a malformed payload is rejected and counted as on Zenoh.
* **Keys**: key expressions are Zenoh's (:class:`zenoh.KeyExpr`, which needs
  no session): ``*`` matches one chunk, ``**`` any number; an invalid key
  raises ValueError when declared.
* **Threads**: each bus delivers on its own thread, in the order published,
  as a Zenoh session calls its handlers on its own threads: a handler that
  blocks holds back that bus's later deliveries and queries, not the sender.
* **Matching**: a publisher matches while some bus's subscription intersects
  its key; a put that matches nothing is gone.
* **Recovery**: a ``recover`` publisher keeps its last
  :data:`common.wire.bus.RECOVER_SAMPLES` payloads, and a ``recover``
  subscription first gets what those hold (late joiners), as Zenoh's
  advanced publisher and subscriber do.
* **Queries**: :meth:`LoopbackBus.query` asks every matching queryable, each
  on its bus's thread, and takes the first valid answer within the timeout.

What it leaves out: loss, reordering, priorities and congestion (a put is
queued, never dropped or blocked), and liveliness tokens. :meth:`LoopbackBus.close`
drops what was not yet delivered; a handler that queries a queryable of its
own bus waits out the timeout (the one thread is busy running the handler).
"""
from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from concurrent.futures import Future, TimeoutError as FutureTimeout
from dataclasses import dataclass, field
from typing import Any, Callable

import zenoh

from common import wire
from common.wire.bus import NORMAL, Priority, wait_for_match
from common.wire.keys import Keys
from common.wire.bus import RECOVER_SAMPLES
from common.wire import Decoder

log = logging.getLogger(__name__)

CLOSE_WAIT_S = 5.0
"""How long :meth:`LoopbackBus.close` waits for a handler that is running to return."""


def key_expr(key: str) -> zenoh.KeyExpr:
    """Zenoh's key expression for ``key``; a ValueError says what is wrong with it."""
    try:
        return zenoh.KeyExpr(key)
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error type
        raise ValueError(f"loopback: {key!r} is not a Zenoh key expression ({exc}); build keys with common.wire.keys") from None


@dataclass(frozen=True)
class Matching:
    """A publisher's matching status, as Zenoh's reads."""

    matching: bool


@dataclass(eq=False)
class _Subscription:
    bus: "LoopbackBus"
    key: zenoh.KeyExpr
    deliver: Callable[[str, bytes], None]


@dataclass(eq=False)
class _Queryable:
    bus: "LoopbackBus"
    key: zenoh.KeyExpr
    reply: Callable[[], bytes | None]


@dataclass(eq=False)
class LoopbackPublisher:
    """A publisher on one key of a :class:`Loopback` (the :class:`common.wire.bus.Publisher` of a loopback bus)."""

    bus: "LoopbackBus"
    key: zenoh.KeyExpr
    recover: bool
    cache: deque = field(default_factory=lambda: deque(maxlen=RECOVER_SAMPLES))

    @property
    def key_expr(self) -> str:
        return str(self.key)

    @property
    def matching_status(self) -> Matching:
        return Matching(self.bus.net.matches(self.key))

    def put(self, payload: bytes) -> None:
        if self.bus.closed:
            raise RuntimeError(f"loopback: {self.bus.process}'s bus is closed; cannot put on {self.key}")
        self.bus.net.route(self, bytes(payload))


class Loopback:
    """One process's stand-in for a router: every bus opened on it reaches the others."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subscriptions: list[_Subscription] = []
        self._queryables: list[_Queryable] = []
        self._recovering: list[LoopbackPublisher] = []

    def bus(self, keys: Keys, *, role: str, process: str) -> "LoopbackBus":
        """A bus for ``process`` of ``role`` on this network (close it, or use it as a context manager)."""
        return LoopbackBus(self, keys, role=role, process=process)

    def matches(self, key: zenoh.KeyExpr) -> bool:
        """Whether some subscription intersects ``key``."""
        with self._lock:
            return any(s.key.intersects(key) for s in self._subscriptions)

    def route(self, publisher: LoopbackPublisher, payload: bytes) -> None:
        """Queue ``payload`` for every subscription that matches ``publisher``'s key (and keep it to recover)."""
        key = publisher.key_expr
        with self._lock:
            if publisher.recover:
                publisher.cache.append(payload)
            for sub in self._subscriptions:
                if sub.key.intersects(publisher.key):
                    sub.bus.enqueue(lambda sub=sub: sub.deliver(key, payload))

    def add_subscription(self, sub: _Subscription, *, recover: bool) -> None:
        with self._lock:
            if recover:  # what the recovering publishers hold first, then (being in the list) everything new
                for publisher in self._recovering:
                    if sub.key.intersects(publisher.key):
                        for payload in publisher.cache:
                            sub.bus.enqueue(lambda key=publisher.key_expr, payload=payload: sub.deliver(key, payload))
            self._subscriptions.append(sub)

    def add_publisher(self, publisher: LoopbackPublisher) -> None:
        if publisher.recover:
            with self._lock:
                self._recovering.append(publisher)

    def add_queryable(self, queryable: _Queryable) -> None:
        with self._lock:
            self._queryables.append(queryable)

    def queryables(self, key: zenoh.KeyExpr) -> list[_Queryable]:
        with self._lock:
            return [q for q in self._queryables if q.key.intersects(key)]

    def remove(self, bus: "LoopbackBus") -> None:
        """Forget everything ``bus`` declared."""
        with self._lock:
            self._subscriptions = [s for s in self._subscriptions if s.bus is not bus]
            self._queryables = [q for q in self._queryables if q.bus is not bus]
            self._recovering = [p for p in self._recovering if p.bus is not bus]


class LoopbackBus:
    """One process's bus on a :class:`Loopback` (see the module docstring for what it keeps of Zenoh)."""

    def __init__(self, net: Loopback, keys: Keys, *, role: str, process: str):
        self.net, self.keys, self.role, self.process = net, keys, role, process
        self.decoders: list[Decoder] = []
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._deliver, name=f"loopback-{process}", daemon=True)
        self._thread.start()

    def __enter__(self) -> "LoopbackBus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed.is_set()

    # -- the bus's thread ---------------------------------------------------------
    def enqueue(self, job: Callable[[], None]) -> None:
        """Run ``job`` on this bus's thread, after what is already queued (nothing once closed)."""
        if not self.closed:
            self._jobs.put(job)

    def _deliver(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None or self.closed:
                return
            job()

    # -- MessageBus -----------------------------------------------------------------
    def publisher(self, key: str, *, priority: Priority = NORMAL, block: bool = True,  # noqa: ARG002 - not modelled
                  recover: bool = False, cache: int | None = None) -> LoopbackPublisher:
        if not isinstance(priority, Priority):
            raise TypeError(f"loopback: priority {priority!r} must be one of common.wire.bus's HIGH, NORMAL, LOW")
        publisher = LoopbackPublisher(self, key_expr(key), recover, deque(maxlen=cache or RECOVER_SAMPLES))
        self.net.add_publisher(publisher)
        return publisher

    def put(self, publisher: LoopbackPublisher, message: Any) -> int:
        payload = wire.encode(message)
        publisher.put(payload)
        return len(payload)

    @staticmethod
    def wait_for_subscribers(publisher: LoopbackPublisher, stop: threading.Event | None = None, *,
                             what: str = "a subscriber", log_every_s: float = 10.0,
                             give_up: Callable[[], bool] | None = None) -> bool:
        return wait_for_match(publisher, stop, what=what, log_every_s=log_every_s, give_up=give_up)

    def subscribe(self, key: str, decoder: Decoder, on_message: Callable[..., None], *, recover: bool = False,
                  with_payload: bool = False) -> None:
        self.decoders.append(decoder)

        def deliver(sample_key: str, payload: bytes) -> None:
            message = decoder.decode(payload, sample_key)
            if message is None:
                return
            try:
                if with_payload:
                    on_message(message, payload)
                else:
                    on_message(message)
            except Exception:  # noqa: BLE001 - a handler bug must not end the bus's thread silently
                log.exception("%s: handler for %s failed", self.process, sample_key)

        self.net.add_subscription(_Subscription(self, key_expr(key), deliver), recover=recover)

    def serve(self, key: str, reply: Callable[[], bytes | None]) -> None:
        self.net.add_queryable(_Queryable(self, key_expr(key), reply))

    def query(self, key: str, decoder: Decoder, timeout_s: float = 2.0) -> Any | None:
        answers = []
        for queryable in self.net.queryables(key_expr(key)):
            answer: Future = Future()

            def ask(queryable=queryable, answer=answer) -> None:
                try:
                    answer.set_result(queryable.reply())
                except Exception as exc:  # noqa: BLE001 - no answer from a queryable that failed, as on Zenoh
                    log.exception("%s: queryable on %s failed", queryable.bus.process, queryable.key)
                    answer.set_exception(exc)

            queryable.bus.enqueue(ask)
            answers.append(answer)
        deadline = time.monotonic() + timeout_s
        for answer in answers:
            try:
                payload = answer.result(timeout=max(0.0, deadline - time.monotonic()))
            except FutureTimeout:  # too late: no answer, as from a Zenoh queryable past the query's timeout
                continue
            except Exception:  # noqa: BLE001 - failed (logged where it ran): no answer
                continue
            if payload is not None:
                message = decoder.decode(payload, key)
                if message is not None:
                    return message
        return None

    @property
    def rejected(self) -> int:
        return sum(d.rejected_total for d in self.decoders)

    def close(self) -> None:
        if self.closed:
            return
        self.net.remove(self)
        self._closed.set()
        self._jobs.put(None)
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=CLOSE_WAIT_S)
            if self._thread.is_alive():
                log.warning("loopback: %s's handler still runs %.0f s after close", self.process, CLOSE_WAIT_S)
