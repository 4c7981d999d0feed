"""The labeller service: streamed states in, the expert's labels out, asynchronously.

::

    service = LabelService(bus, Dispatcher(backend), reporter)
    service.run()          # until a Control(stop) arrives and everything received is labelled

It takes every :class:`StateBatch` on ``states/*``, counts gaps in each rig's
sequence numbers, hands the batch to the dispatcher (sticky by episode, a
bounded number of calls per worker) with the payload's bytes as they came
(validated by the subscription's decoder, which counts a malformed one and
drops it; not encoded again), and publishes each :class:`LabelledBatch`
on ``labels/<rig>`` (with BLOCK congestion control: labelled data must
arrive), where the learner stores it and the actor counts it as answered.
On ``stop`` it labels what it has received and exits with its totals; if no
learner listens by then (it stopped first, or died), it waits for one at most
``undelivered_after_s`` and then drops those labels, counted as
``labeler/undelivered`` and logged, instead of waiting for ever.

It keeps the payloads of the last ``HELD_BATCHES`` batches it published, and publishes those a learner asks
for (a :class:`Wanted` on ``wanted``: batches it lacks, see :mod:`learner.service`) once more, at most
``REPUBLISH_TIMES`` times each, counted as ``labeler/republished`` (the numbers it no longer holds as
``labeler/not_held``).

With a :class:`~labeler.journal.Journal` its totals span its restarts: a batch
an earlier incarnation published is labelled and published again (the
learner stores it once), but counted as ``labeler/relabelled``, not again as
labelled; and the numbers an earlier incarnation saw are no gaps.
"""
from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict, deque

from common.wire import metrics as m
from common import wire
from common.wire.bus import HIGH, MessageBus
from common.wire.messages import STOP, Control, LabelledBatch, StateBatch, Wanted
from common.roles import LMPC, NONE
from common.wire.sequence import BatchNumbers
from labeler.dispatch import Dispatcher
from labeler.journal import Entry, Journal

log = logging.getLogger(__name__)

RETRY_BACKOFF_S = 0.5
"""A call lost with its worker is submitted again after this, doubled per loss in a row: Ray restarts a killed
worker in a few seconds, and without a wait the five retries failed within 13 ms and the worker was given up."""
LABELS_CACHE = 4096
"""Label batches kept per rig for a learner that restarts. A restarted labeller service labels the actor's cached
batches again, up to 256 single-state ones at once under beta 1, and with a cache of 256 those pushed out the
batches a learner killed right after had not yet stored (14 lost in a drill with 5 s between faults)."""
HELD_BATCHES = 8192
"""Published label payloads kept, over every rig, for a learner that asks for them (a few MB; at a fleet's 60
labels a second, the last two minutes: a learner asks within seconds)."""
REPUBLISH_TIMES = 3
"""Times one batch is published again on request at most (a learner asks up to five times; a bound for any other
asker)."""
GIVE_UP_AFTER = 6
"""Losses in a row after which a worker is given up (0.5 + 1 + ... + 16 s of retries first)."""

ROLE = "labeler"

CALLS_EVERY_S = 5.0
"""How often the service asks the workers for their seconds in calls (a call of each worker, queued behind its
labels, collected by the service's loop without waiting)."""


class LabelService:
    """Feeds the dispatcher from the bus and publishes what it returns."""

    def __init__(self, bus: MessageBus, dispatcher: Dispatcher, reporter: m.Reporter, *, poll_s: float = 0.02,
                 undelivered_after_s: float = 10.0, journal: Journal | None = None):
        self.bus = bus
        self.undelivered_after_s = undelivered_after_s
        """Once stopping, how long a result waits for a learner to listen before it is dropped (and counted)."""
        self._stop_seen: float | None = None
        self.dispatcher = dispatcher
        self.report = reporter
        self.poll_s = poll_s
        self.stopping = threading.Event()
        self._numbers = BatchNumbers()
        """The state batches received by this process, per rig (urgent batches overtake the others; recovered ones
        come late): each is labelled once."""
        self._seen = BatchNumbers()
        """The state batches received by any incarnation (those journaled, then this one's): what the gaps are of."""
        self.journal = journal
        if journal is not None:
            for rig, seq in sorted(journal.entries):
                self._seen.first(rig, seq)
            done = journal.totals
            for name, value in ((m.LABELLED, done["rows"] - done["failed"]), (m.FAILED, done["failed"]),
                                (m.FALLBACK, done["fallback"]), (m.WARM, done["warm"]), (m.BUSY_S, done["busy_s"])):
                reporter.set_counter(name, value)
        self._last_active: float | None = None
        self._occupied_counted = 0.0
        self._stats = getattr(dispatcher.backend, "stats", None)
        """The pool's figures of its workers (their seconds in calls), waiting for them, if the backend has them."""
        self._poll_stats = getattr(dispatcher.backend, "poll_stats", self._stats)
        """The workers' figures without waiting (a pool's), or at once (workers in this process)."""
        self._calls_due = 0.0
        self._calls_read: dict[str, float] = {}
        """Each worker's seconds in calls at the last read (labeler/call_s counts what they added since)."""
        self._publishers: dict[str, object] = {}
        self._held: OrderedDict[tuple[str, int], list] = OrderedDict()
        """(rig, seq) -> [payload, times published again], the newest HELD_BATCHES published."""
        self._wanted: deque[Wanted] = deque(maxlen=256)
        """Requests from a learner, answered on the service's loop (where labels are published)."""
        self._labels_decoder = wire.Decoder(LabelledBatch, where="labeler results")
        self._lock = threading.Lock()
        for name in dispatcher.workers:
            reporter.rate(m.worker_metric(name, "labels_per_s"), m.worker_metric(name, "labelled"))
        reporter.rate(m.LABELS_PER_S, m.LABELLED)
        reporter.rate(m.BUSY_WORKERS, m.BUSY_S)
        reporter.rate(m.OCCUPIED_WORKERS, m.OCCUPIED_S)
        reporter.extra = self.rates

    def rates(self) -> dict:
        """Fallback, failure and warm-start fractions of everything labelled so far."""
        c = self.report.counters
        total = c.get(m.LABELLED, 0) + c.get(m.FAILED, 0)
        if not total:
            return {}
        return {m.FALLBACK_RATE: c.get(m.FALLBACK, 0) / total, m.FAILURE_RATE: c.get(m.FAILED, 0) / total,
                m.WARM_FRACTION: c.get(m.WARM, 0) / total}

    def start(self) -> None:
        pids = getattr(self.dispatcher.backend, "pids", None)
        if pids is not None:  # the workers' process ids, once they are up (operators and tests use them)
            threading.Thread(target=self._report_pids, args=(pids,), name="labeler-pids", daemon=True).start()
        keys = self.bus.keys
        self.bus.subscribe(keys.all_states, wire.Decoder(StateBatch, where="labeler states"), self._on_states,
                           recover=True, with_payload=True)
        self.bus.subscribe(keys.control, wire.Decoder(Control, where="labeler control"), self._on_control)
        self.bus.subscribe(keys.wanted, wire.Decoder(Wanted, where="labeler wanted"), self._wanted.append)

    def _report_pids(self, pids) -> None:
        try:
            for worker, pid in pids().items():
                self.report.gauge(m.worker_metric(worker, "pid"), pid)
        except Exception:  # noqa: BLE001 - figures only
            log.debug("labeler: could not read the workers' pids", exc_info=True)

    def _read_calls(self, read=None) -> None:
        """Count the seconds in calls each worker added since the last read (a worker whose figure fell was
        restarted: its new process's seconds are new), so that labeler/call_s adds up over the workers' restarts, as
        busy_s and occupied_s do. ``read``: how (default: waiting for every worker, once the pool is drained)."""
        try:
            figures = (read or self._stats)()
        except Exception:  # noqa: BLE001 - figures only; the pool's calls go on
            log.debug("labeler: could not read the workers' figures", exc_info=True)
            return
        added = 0.0
        for worker, f in figures.items():
            now, before = f.get("call_s", 0.0), self._calls_read.get(worker, 0.0)
            added += now - before if now >= before else now
            self._calls_read[worker] = now
        self.report.count(m.CALL_S, added)

    def _on_states(self, batch: StateBatch, payload: bytes) -> None:
        with self._lock:
            if not self._numbers.first(batch.rig, batch.seq):
                # an actor sends a batch unanswered for a while once more (Zenoh's recovery can miss a batch sent
                # just before this service subscribed), and a recovering subscriber may fetch one it had: expected
                log.debug("labeler: batch %s/%d arrived again; ignored (labelled once)", batch.rig, batch.seq)
                self.report.count("labeler/duplicates")
                return
            self._seen.first(batch.rig, batch.seq)
            self.report.gauge(m.GAPS, self._seen.missing)
        self.report.count(m.STATES_RECEIVED, len(batch.states))
        if self._last_active is None:
            self._last_active = time.monotonic()
        self.dispatcher.add(batch, payload)  # the bytes the decoder accepted: the workers decode them again

    def _give_up(self) -> bool:
        """Whether a result waiting for a learner is dropped: only once stopping, after the bound."""
        if not self.stopping.is_set():
            return False
        now = time.monotonic()
        self._stop_seen = self._stop_seen or now
        return now - self._stop_seen >= self.undelivered_after_s

    def _on_control(self, message: Control) -> None:
        if message.command == STOP and message.role in ("*", ROLE):
            log.info("labeler: stop received; labelling what is queued, then exiting")
            self.stopping.set()

    def run(self, *, idle_exit_s: float = 1.0) -> dict:
        """Label until stopped and drained (nothing queued or in flight for ``idle_exit_s``); the totals."""
        idle_since = None
        while True:
            for job, payload in self.dispatcher.pump(self.poll_s):
                self._publish(payload)
            while self._wanted:
                self._republish(self._wanted.popleft())
            self.report.gauge(m.IN_FLIGHT, self.dispatcher.in_flight)
            self.report.gauge(m.QUEUE, self.dispatcher.queued)
            self.report.gauge(m.RESUBMITTED, self.dispatcher.resubmitted)
            self.report.gauge(m.WORKERS, self.dispatcher.live_workers)
            occupied = self.dispatcher.occupied_s  # a counter, so that it adds up over restarts as busy_s does
            self.report.count(m.OCCUPIED_S, occupied - self._occupied_counted)
            self._occupied_counted = occupied
            if self._poll_stats is not None and time.monotonic() >= self._calls_due:
                self._calls_due = time.monotonic() + CALLS_EVERY_S
                self._read_calls(self._poll_stats)
            if self.stopping.is_set():
                if self.dispatcher.pending_states == 0:
                    idle_since = idle_since or time.monotonic()
                    if time.monotonic() - idle_since >= idle_exit_s:
                        break
                else:
                    idle_since = None
        if self._stats is not None:  # the last figures, drained
            self._read_calls()
        return self.report.snapshot()

    def _republish(self, wanted: Wanted) -> None:
        """Publish once more the batches a learner asked for that this service still holds."""
        again = not_held = 0
        for seq in wanted.seqs.tolist():
            held = self._held.get((wanted.rig, seq))
            if held is None or held[1] >= REPUBLISH_TIMES:
                not_held += 1
                continue
            held[1] += 1
            self._publishers[wanted.rig].put(held[0])  # held: published, so its rig's publisher exists
            again += 1
        self.report.count(m.REPUBLISHED, again)
        self.report.count(m.NOT_HELD, not_held)
        log.info("labeler: %s asked for %d batches: %d published again, %d not held", wanted.rig, len(wanted.seqs),
                 again, not_held)

    def _publish(self, payload: bytes) -> None:
        labels = self._labels_decoder.decode(payload, "worker result")
        if labels is None:  # a worker of another version, or a bug: counted by the decoder
            return
        publisher = self._publishers.get(labels.rig)
        if publisher is None:
            publisher = self._publishers[labels.rig] = self.bus.publisher(self.bus.keys.labels(labels.rig), priority=HIGH,
                                                                                  recover=True, cache=LABELS_CACHE)
        n = len(labels.states)
        if not self.bus.wait_for_subscribers(publisher, what="the learner", give_up=self._give_up):
            self.report.count(m.UNDELIVERED, n)
            log.error("labeler: no learner listens on %s %.0f s after the stop; dropped %d labels of %s "
                      "(%d undelivered in all); stop the labeller before the learner to keep them",
                      publisher.key_expr, self.undelivered_after_s, n, labels.rig, self.report.counters[m.UNDELIVERED])
            return
        failed = labels.failed
        fallback = sum(s == LMPC for s in labels.solvers)
        busy_s = float(labels.solve_ms.sum()) / 1e3
        r = self.report
        again = self.journal is not None and not self.journal.first(labels.rig, labels.seq)
        if self.journal is not None and not again:  # written before the labels go: a kill between leaves it counted
            self.journal.append(Entry(labels.rig, labels.seq, n, failed, fallback, int(labels.warm.sum()), busy_s))
        publisher.put(payload)
        self._held[(labels.rig, labels.seq)] = [payload, 0]
        self._held.move_to_end((labels.rig, labels.seq))
        while len(self._held) > HELD_BATCHES:
            self._held.popitem(last=False)
        if self._last_active is not None:
            now = time.monotonic()
            r.count(m.ACTIVE_S, now - self._last_active)
            self._last_active = now
        r.count(m.worker_metric(labels.worker, "labelled"), n)
        if again:  # an earlier incarnation published this batch: the learner stores it once, and it counts once
            r.count(m.RELABELLED, n)
            return
        r.count(m.LABELLED, n - failed)
        r.count(m.FAILED, failed)
        r.count(m.FALLBACK, fallback)
        r.count(m.WARM, int(labels.warm.sum()))
        r.count(m.BUSY_S, busy_s)
        for ms, warm, solver in zip(labels.solve_ms, labels.warm, labels.solvers):
            if solver != NONE:
                r.sample(m.SOLVE_MS, float(ms))
                r.sample(m.WARM_SOLVE_MS if warm else m.COLD_SOLVE_MS, float(ms))
        if labels.urgent:
            r.sample("labeler/urgent_ms", (time.time() - labels.sent) * 1e3)
