"""Metric names (``role/metric``) and the once-a-second reporter every process runs.

::

    with Reporter(bus, interval_s=1.0) as report:     # publishes Metrics on the bus's own key
        report.count(DROPPED)                        # counters only grow
        report.gauge(POLICY_VERSION, 3)              # gauges hold their last value
        report.sample(CONTROL_MS, 0.21)              # samples feed a rolling median / p99

Counters span every incarnation of a process: with ``carry=RUN_DIR/counters/LINEAGE.json`` the reporter
starts from the counters a killed predecessor of the same lineage last wrote there, and writes its own
(atomically) with every report, so that a restart goes on counting where the dead process stopped (to within
its last second; the roles that keep a ledger set the exact totals from it with :meth:`Reporter.set_counter`).
"""
from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections import deque
from pathlib import Path
from typing import Callable

import numpy as np

from common.wire.bus import MessageBus
from common.wire.messages import Metrics

log = logging.getLogger(__name__)

# Every process.
REJECTED = "rejected"
"""Payloads its subscribers rejected (malformed, wrong version, bad schema, non-finite)."""
DROPPED = "dropped"
"""States it dropped (the actor in --realtime mode, oldest first)."""
GAPS = "gaps"
"""Batch sequence numbers below the highest received that have not (yet) come."""

# Actor.
STATES_PER_S = "actor/states_per_s"
STATES_VISITED = "actor/states_visited"
STATES_SENT = "actor/states_sent"
LABELS_RECEIVED = "actor/labels_received"
OUTSTANDING = "actor/outstanding"
EXPIRED = "actor/expired"
"""States whose labels did not come back within the actor's label_timeout_s (written off as lost in transit)."""
RESENT = "actor/resent"
"""Batches sent once more, the same batch and number, after resend_after_s unanswered (the labeller takes a number once)."""
LABELS_LATE = "actor/labels_late"
"""Labels that came after their states were written off (the learner stores them all the same)."""
CONTROL_MS = "actor/control_ms"
EPISODES = "actor/episodes"
FALLS = "actor/falls"
GOALS = "actor/goals"
TIMEOUTS = "actor/timeouts"
POLICY_VERSION = "actor/policy_version"
POLICY_LAG_VERSIONS = "actor/policy_lag_versions"
POLICY_LAG_S = "actor/policy_lag_s"
SWAPS = "actor/swaps"
WEIGHTS_STALE = "actor/weights_stale"
"""Weights no newer than the newest it was offered (a repeat, or a replayed old version), ignored."""
RIGS = "actor/rigs"
"""Rigs the actor drives (a fleet; per rig: actor/rig/NAME/...)."""
DRIVING_S = "actor/driving_s"
"""Seconds since this actor process began driving (its rigs' wait_s over this is the share they waited)."""
LABEL_WAIT_S = "actor/label_wait_s"
"""Seconds the rigs spent waiting for labels (their expert's turns, their bound on states outstanding), summed."""
EXPERT_STEPS = "actor/expert_steps"
EXPERT_LATE = "actor/expert_late"
BETA = "actor/beta"
# The real rig's loop (actors/ros/rig.py).
STATE_AGE_MS = "actor/state_age_ms"
"""Age of the state a control step acts on: from its source timestamp (or its arrival) to the step (ms)."""
SEND_MS = "actor/send_ms"
"""Time to encode and put one motor command (ms)."""
FRAMES_MISSED = "actor/frames_missed"
"""Camera frames the control loop did not act on (skipped, refused or never sent)."""
STATES_REFUSED = "actor/states_refused"
"""Rig states refused: malformed, stale, non-finite or off the board."""
WATCHDOG_STOPS = "actor/watchdog_stops"
"""Zero-velocity commands the watchdog sent (no state, or no command, for too long)."""

# Labeller service.
LABELS_PER_S = "labeler/labels_per_s"
LABELLED = "labeler/labelled"
FAILED = "labeler/failed"
FALLBACK = "labeler/fallback"
WARM = "labeler/warm"
SOLVE_MS = "labeler/solve_ms"
WARM_SOLVE_MS = "labeler/warm_solve_ms"
COLD_SOLVE_MS = "labeler/cold_solve_ms"
FALLBACK_RATE = "labeler/fallback_rate"
FAILURE_RATE = "labeler/failure_rate"
WARM_FRACTION = "labeler/warm_fraction"
IN_FLIGHT = "labeler/in_flight"
QUEUE = "labeler/queue"
STATES_RECEIVED = "labeler/states_received"
RESUBMITTED = "labeler/resubmitted"
UNDELIVERED = "labeler/undelivered"
"""Labels dropped because no learner listened when the service was told to stop (counted, never silent)."""
WORKERS = "labeler/workers"
ACTIVE_S = "labeler/active_s"
"""Seconds from the first state received to the last label published (added up over restarts)."""
RELABELLED = "labeler/relabelled"
"""Labels of batches an earlier incarnation of the service had published (after a restart): published again, for
a learner that may have missed them, but not counted as labelled twice."""
REPUBLISHED = "labeler/republished"
"""Labelled batches published once more because the learner asked for them (a Wanted)."""
NOT_HELD = "labeler/not_held"
"""Batch numbers the learner asked for that this service no longer holds (or never published)."""
BUSY_S = "labeler/busy_s"
"""Seconds the workers spent solving: the labels' ``solve_ms`` (planner, fallback, tracker) summed over workers."""
OCCUPIED_S = "labeler/occupied_s"
"""Seconds the workers had at least one call in flight, summed over workers (added up over restarts): over ``active_s`` and the workers, the share of the time the pool was given work; ``busy_s`` is lower by each
call's cost around its solves."""
CALL_S = "labeler/call_s"
"""Seconds the workers spent in their calls, as each worker counts them (decoding, labelling, encoding), summed
over the workers (read from the pool every few seconds, added up over their restarts): between ``busy_s`` (the solves) and
``occupied_s`` (the dispatcher's spans, which add the pool's transport and the wait for a result to be collected)."""
OCCUPIED_WORKERS = "labeler/occupied_workers"
"""Workers with a call in flight on average since the last report (the growth of occupied_s per second)."""
BUSY_WORKERS = "labeler/busy_workers"
"""Workers busy on average since the last report (the growth of busy_s per second); over labeler/workers, the
pool's busy fraction."""

# Learner.
DATASET_SIZE = "learner/dataset_size"
STORED = "learner/stored"
DUPLICATES_IGNORED = "learner/duplicates_ignored"
"""Labelled pairs that arrived again (a recovered batch the learner had) and were not stored twice."""
MISSING = "learner/missing"
"""Batch numbers below the highest stored of their rig that have not come (gaps the learner asks for)."""
WANTED = "learner/wanted"
"""Batch numbers the learner asked the labeller service for (each ask counted)."""
INCREMENTS = "learner/increments"
LOSS = "learner/loss"
VAL_LOSS = "learner/val_loss"
TRAIN_S = "learner/train_s"
SINCE_TRAINING = "learner/since_training"
BACKLOG = "learner/backlog"
"""Pairs a training took in when it began: the increment, or more when the learner falls behind its intake."""

# Evaluator.
EVAL_DISTANCE = "evaluator/distance"
EVAL_SUCCESS = "evaluator/success_rate"
EVAL_VERSION = "evaluator/version"


def rig_metric(rig: str, name: str) -> str:
    """A per-rig metric of a fleet such as ``actor/rig/rig-3/states_per_s``; ``batches_sent`` is the batches the rig
    numbered and sent, 0 to it minus one (what the learner's ledger is checked against); ``wait_s`` the time it
    waited for labels, and ``wait_fraction`` its rate (the share of the last report's interval it waited)."""
    return f"actor/rig/{rig}/{name}"


def rig_figures(values: dict[str, float], names: tuple[str, ...]) -> dict[str, dict[str, float]]:
    """The per-rig figures among ``values`` (:func:`rig_metric`) whose name is one of ``names``: rig -> name ->
    value."""
    figures: dict[str, dict[str, float]] = {}
    for key, value in values.items():
        parts = key.split("/")
        if len(parts) == 4 and parts[:2] == ["actor", "rig"] and parts[3] in names:
            figures.setdefault(parts[2], {})[parts[3]] = value
    return figures


def worker_metric(worker: str, name: str) -> str:
    """A per-worker metric such as ``labeler/worker/w0/labels_per_s``."""
    return f"labeler/worker/{worker}/{name}"


class Window:
    """The last ``size`` samples of one quantity, for medians and percentiles."""

    def __init__(self, size: int = 2048):
        self.values: deque[float] = deque(maxlen=size)

    def add(self, value: float) -> None:
        self.values.append(float(value))

    def percentile(self, q: float) -> float | None:
        return float(np.percentile(self.values, q)) if self.values else None


class Reporter:
    """Counters, gauges and sample windows of one process, published as Metrics once a second."""

    def __init__(self, bus: MessageBus, *, interval_s: float = 1.0, extra: Callable[[], dict] | None = None,
                 lineage: str | None = None, carry: Path | None = None):
        self.bus = bus
        self.interval_s = interval_s
        self.extra = extra
        self.lineage = lineage or bus.role
        """What a restart of this process goes on as (Metrics.lineage)."""
        self.carry = Path(carry) if carry is not None else None
        """Where this lineage's counters are kept across restarts (None: not kept)."""
        self.counters: dict[str, float] = read_counters(self.carry) if self.carry is not None else {}
        self.carried = dict(self.counters)
        """The counters the predecessors of this lineage left (empty for the first process)."""
        if self.carried:
            log.info("metrics: %s goes on from the counters its predecessors left in %s", self.lineage, self.carry)
        self.gauges: dict[str, float] = {}
        self.windows: dict[str, Window] = {}
        self.rates: dict[str, tuple[str, float, float]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._publisher = bus.publisher(bus.keys.metrics(bus.role, bus.process))
        self._thread = threading.Thread(target=self._run, name=f"metrics-{bus.process}", daemon=True)
        self.last: dict[str, float] = {}

    def __enter__(self) -> "Reporter":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def count(self, name: str, by: float = 1) -> None:
        with self._lock:
            self.counters[name] = self.counters.get(name, 0) + by

    def set_counter(self, name: str, value: float) -> None:
        """Set a counter to a total known exactly (a ledger's), across incarnations."""
        with self._lock:
            self.counters[name] = value

    def gauge(self, name: str, value: float | None) -> None:
        with self._lock:
            if value is None:
                self.gauges.pop(name, None)
            else:
                self.gauges[name] = float(value)

    def sample(self, name: str, value: float) -> None:
        with self._lock:
            self.windows.setdefault(name, Window()).add(value)

    def rate(self, name: str, counter: str) -> None:
        """Publish ``name`` as the per-second growth of ``counter`` between reports."""
        self.rates[name] = (counter, 0.0, time.monotonic())

    def snapshot(self) -> dict[str, float]:
        """Every figure now: counters, gauges, rates, and median / p90 / p99 of each window."""
        with self._lock:
            values = dict(self.counters)
            values.update(self.gauges)
            for name, window in self.windows.items():
                for label, q in (("median", 50), ("p90", 90), ("p99", 99)):
                    v = window.percentile(q)
                    if v is not None:
                        values[f"{name}_{label}"] = v
            now = time.monotonic()
            for name, (counter, before, since) in list(self.rates.items()):
                current = self.counters.get(counter, 0.0)
                if now > since:
                    values[name] = (current - before) / (now - since)
                self.rates[name] = (counter, current, now)
        values[REJECTED] = float(self.bus.rejected) + values.get(REJECTED, 0.0)
        if self.extra is not None:
            values.update(self.extra())
        return {k: float(v) for k, v in values.items() if v is not None and np.isfinite(v)}

    def _keep(self) -> None:
        """Write the counters (the bus's rejections folded in) where a restart of this lineage finds them."""
        with self._lock:
            counters = dict(self.counters)
        counters[REJECTED] = float(self.bus.rejected) + counters.get(REJECTED, 0.0)
        try:
            write_counters(self.carry, counters)
        except OSError:
            log.warning("metrics: could not keep the counters in %s", self.carry, exc_info=True)

    def publish(self, final: bool = False) -> dict[str, float]:
        values = self.snapshot()
        self.last = values
        if self.carry is not None:
            self._keep()
        message = Metrics(role=self.bus.role, process=self.bus.process, lineage=self.lineage, time=time.time(),
                          values=values, final=final)
        try:
            self.bus.put(self._publisher, message)
        except Exception:  # noqa: BLE001 - a closed session at exit; the figures are also returned
            log.debug("metrics: could not publish", exc_info=True)
        return values

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.publish()

    def close(self, final: bool = True) -> dict[str, float]:
        """Stop the timer and publish the totals once more (``final``); later calls return those totals."""
        if self._stop.is_set():
            return self.last
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2 * self.interval_s + 1)
        return self.publish(final=final)


def read_counters(path: Path) -> dict[str, float]:
    """The counters kept at ``path`` (empty when there are none, or the file is unreadable: logged)."""
    try:
        raw = json.loads(Path(path).read_text())
    except FileNotFoundError:
        return {}
    except (OSError, ValueError) as exc:
        log.warning("metrics: the counters kept in %s are unreadable (%s); counting from zero", path, exc)
        return {}
    if not isinstance(raw, dict):
        return {}
    return {str(k): float(v) for k, v in raw.items() if isinstance(v, (int, float)) and np.isfinite(v)}


def write_counters(path: Path, counters: dict[str, float]) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(counters))
    os.replace(tmp, path)
