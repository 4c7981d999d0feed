"""The learner service: store every labelled pair, retrain every increment, publish the weights.

::

    service = LearnerService(bus, OnlineLearner(config, board="brio"), run_dir, reporter)
    service.start(); service.run()      # until a Control(stop), then the totals

* Every :class:`LabelledBatch` on ``labels/*`` is appended to the run's
  dataset shards (``RUN_DIR/data``) as it arrives, failed rows included
  (they are kept, never trained on), and added to the learner; its number
  goes to the batch ledger (:mod:`learner.resume`), so that a batch that
  comes again, now or after a restart, is stored once.
* With ``resume``, the service goes on from what a stopped (or killed)
  learner of the same run directory left: its pairs, its ledger and its
  newest weights, whose version the next one follows.
* A training thread retrains whenever the learner is due (1000 new pairs by
  default), while intake and storage go on; each new version is written to
  ``RUN_DIR/weights/v0001.safetensors``, ... and published as
  :class:`Weights` (model file bytes and SHA-256, its training's wall time
  and loss) at a lower priority than states, with BLOCK congestion control.
* A queryable on ``weights/latest`` answers with the newest version, so an
  actor that starts (or restarts) late drives with it at once.
* A batch number of a rig that stays missing (below the highest stored of
  that rig) for ``WANT_AFTER_S`` is asked for on ``wanted``
  (:class:`Wanted`), again every ``WANT_AFTER_S`` up to ``WANT_TIMES``
  times; the labeller service publishes what it still holds once more.
  Zenoh's recovery fills most gaps within a second, but not every one: a
  restarted subscriber's history can miss whole publishers (a probe with no
  project code, ``docs/results.md`` 2026-12-24: 1 restart in 6 got none of
  the cached samples of 2 of 4 publishers, only their live ones; compare
  ros2/rmw_zenoh issue 976), and a drill lost 45 consecutive batches of one
  rig that way after the learner's restart.
"""
from __future__ import annotations

import hashlib
import logging
import math
import queue
import threading
import time
from pathlib import Path

import numpy as np

from common.wire import metrics as m
from common.files import modelfile
from common import wire
from common.files.dataset import SOURCES, Samples, ShardWriter
from common.heap import release_free_memory
from common.wire.messages import MAX_WANTED, STOP, Control, LabelledBatch, Wanted, Weights
from common.files.modelfile import PolicyWeights
from common.wire.sequence import BatchNumbers
from common.wire.bus import LOW, NORMAL, MessageBus
from learner.online import OnlineLearner
from learner.resume import Ledger, Resumed, resume

log = logging.getLogger(__name__)

ROLE = "learner"
WANT_AFTER_S = 3.0
"""A batch number missing this long is asked for (Zenoh's own recovery fills a gap within a second or two)."""
WANT_TIMES = 5
"""Asks per missing number, WANT_AFTER_S apart; then it stays a gap (the labeller no longer holds it)."""


def to_samples(labels: LabelledBatch) -> Samples:
    """The dataset rows of a labelled batch: visited states, labels and provenance."""
    return Samples.build(
        labels.states, labels.commands, episode=labels.episode, step=labels.steps, source=SOURCES[1],
        solver=list(labels.solvers), status=list(labels.statuses), solve_ms=labels.solve_ms, warm=labels.warm,
        policy_version=labels.policy_version, state_id=labels.state_ids, waypoint=labels.waypoints,
        teacher=labels.teacher,
    )


def _figure(training: dict, key: str) -> float:
    """``training[key]`` as a Weights field takes it: a finite number >= 0, else 0 (not known: an initial network)."""
    value = training.get(key)
    return float(value) if isinstance(value, (int, float)) and math.isfinite(value) and value >= 0 else 0.0


class LearnerService:
    """Intake, storage and training of the online learner."""

    def __init__(self, bus: MessageBus, learner: OnlineLearner, run_dir: Path, reporter: m.Reporter, *,
                 meta: dict | None = None, resume_run: bool = False):
        self.bus, self.learner, self.report = bus, learner, reporter
        self.run_dir = Path(run_dir)
        self.resumed: Resumed | None = resume(self.run_dir, learner) if resume_run else None
        self.writer = ShardWriter(self.run_dir / "data", meta=dict(meta or {}, board=learner.board), sync=False)
        self.stopping = threading.Event()
        self._inbox: queue.Queue = queue.Queue()
        self._latest: bytes | None = None
        self._weights = bus.publisher(bus.keys.weights, priority=LOW)
        self._trainer = threading.Thread(target=self._train_loop, name="learner-train", daemon=True)
        self._stored = self.resumed.samples if self.resumed else 0
        if self.resumed:  # the rows stored by every incarnation: what the shards hold
            reporter.set_counter(m.STORED, self._stored)
        self._numbers = self.resumed.numbers if self.resumed else BatchNumbers()
        """The labelled batches stored, per rig (a batch recovered twice is stored once)."""
        self._recent: set = self.resumed.recent if self.resumed else set()
        """(episode, state_id) of the last rows a stopped learner stored (a resumed learner's repeats)."""
        self._ledger = Ledger(self.run_dir / "data")
        self._wanted = bus.publisher(bus.keys.wanted, priority=NORMAL)
        self._asks: dict[tuple[str, int], list] = {}
        """(rig, seq) missing -> [when it was first seen missing, asks so far]."""
        self._next_want = 0.0
        self._received_at = time.monotonic()
        self.increments: list[dict] = []
        if learner.latest() is not None:
            self._latest = wire.encode(self._message(learner.latest()))

    def start(self) -> None:
        keys = self.bus.keys
        self.bus.subscribe(keys.all_labels, wire.Decoder(LabelledBatch, where="learner labels"), self._inbox.put,
                           recover=True)
        self.bus.subscribe(keys.control, wire.Decoder(Control, where="learner control"), self._on_control)
        self.bus.serve(keys.weights_latest, lambda: self._latest)
        self._trainer.start()

    def _on_control(self, message: Control) -> None:
        if message.command == STOP and message.role in ("*", ROLE):
            log.info("learner: stop received; storing what arrives, then exiting")
            self.stopping.set()

    def run(self, *, idle_exit_s: float = 1.0) -> dict:
        """Store until stopped and nothing has arrived for ``idle_exit_s``; the totals."""
        try:
            while True:
                self._want()
                try:
                    labels = self._inbox.get(timeout=0.1)
                except queue.Empty:
                    if self.stopping.is_set() and time.monotonic() - self._received_at >= idle_exit_s:
                        break
                    continue
                self._store(labels)
        finally:
            self.writer.close()
            self._ledger.close()
            self.stopping.set()
            self._trainer.join(timeout=120)
        return self.report.snapshot()

    def _store(self, labels: LabelledBatch) -> None:
        self._received_at = time.monotonic()
        if not self._numbers.first(labels.rig, labels.seq):  # again: stored once
            self.report.count(m.DUPLICATES_IGNORED, len(labels.states))
            return
        if self._stored_before(labels):  # a dead learner stored its frame but not its ledger line: write the line
            self._ledger.append(labels.rig, labels.seq, len(labels.states))
            self.report.count(m.DUPLICATES_IGNORED, len(labels.states))
            return
        samples = to_samples(labels)
        self.writer.append(samples)
        self._ledger.append(labels.rig, labels.seq, len(samples))
        self._stored += len(samples)
        self.learner.add(samples)
        self.report.count(m.STORED, len(samples))
        self.report.gauge(m.DATASET_SIZE, self.learner.size)
        self.report.gauge(m.SINCE_TRAINING, self.learner.since_training)

    def _want(self, now: float | None = None) -> None:
        """Ask for the batch numbers missing for WANT_AFTER_S (at most once a second; see the module docstring)."""
        now = time.monotonic() if now is None else now
        if now < self._next_want:
            return
        self._next_want = now + 1.0
        missing = {(rig, seq) for rig in self._numbers.rigs for seq in self._numbers.missing_of(rig)}
        for key in set(self._asks) - missing:  # came, at last
            del self._asks[key]
        wanted: dict[str, list[int]] = {}
        for key in sorted(missing):
            ask = self._asks.setdefault(key, [now, 0])
            if ask[1] < WANT_TIMES and now - ask[0] >= WANT_AFTER_S * (ask[1] + 1):
                ask[1] += 1
                wanted.setdefault(key[0], []).append(key[1])
        self.report.gauge(m.MISSING, len(missing))
        for rig, seqs in wanted.items():
            for i in range(0, len(seqs), MAX_WANTED):
                chunk = seqs[i:i + MAX_WANTED]
                self.bus.put(self._wanted, Wanted(rig=rig, seqs=np.asarray(chunk, np.int64), time=time.time()))
                self.report.count(m.WANTED, len(chunk))
            log.info("learner: asked for %d batches of %s missing for %.0f s or more (%s...)", len(seqs), rig,
                     WANT_AFTER_S, seqs[:5])

    def _stored_before(self, labels: LabelledBatch) -> bool:
        """Whether a stopped learner stored this batch but not its ledger line (it died between the two)."""
        if not self._recent:
            return False
        return all((labels.episode, int(i)) in self._recent for i in labels.state_ids)

    def _train_loop(self) -> None:
        while not self.stopping.is_set():
            if not self.learner.due():
                time.sleep(0.05)
                continue
            backlog = self.learner.since_training  # the pairs this training takes in: an increment, or more if behind
            self.report.gauge(m.BACKLOG, backlog)
            try:
                policy = self.learner.train(stop=self.stopping.is_set)
            except Exception:  # noqa: BLE001 - a failed training must not lose the data being stored
                log.exception("learner: training failed; will retry at the next increment")
                time.sleep(1.0)
                continue
            if self.stopping.is_set():
                break  # cut short by the stop: not a full increment, not published
            self._publish(policy, backlog)
            release_free_memory()  # an increment's batches and gradients

    def _message(self, policy: PolicyWeights) -> Weights:
        data = modelfile.dumps(policy)
        training = policy.meta.training
        return Weights(version=policy.meta.policy_version, sha256=hashlib.sha256(data).hexdigest(), model=data,
                       board=policy.meta.board, samples=policy.meta.dataset_size, time=time.time(),
                       train_s=_figure(training, "train_s"), loss=_figure(training, "train_loss"))

    def _publish(self, policy: PolicyWeights, backlog: int = 0) -> None:
        version = policy.meta.policy_version
        path = modelfile.save(self.run_dir / "weights" / f"v{version:04d}.safetensors", policy)
        message = self._message(policy)
        payload = wire.encode(message)
        self._latest = payload
        self._weights.put(payload)
        training = policy.meta.training
        row = {"version": version, "samples": policy.meta.dataset_size, "train_s": round(training["train_s"], 3),
               "loss": training["train_loss"], "val_loss": training["val_loss"], "epochs": training["epochs"],
               "steps": training.get("steps"), "backlog": backlog, "published": message.time, "path": str(path)}
        self.increments.append(row)
        r = self.report
        r.gauge(m.INCREMENTS, len(self.increments))
        r.gauge(m.LOSS, row["loss"])
        if row["val_loss"] == row["val_loss"]:
            r.gauge(m.VAL_LOSS, row["val_loss"])
        r.gauge(m.TRAIN_S, row["train_s"])
        log.info("learner: published v%d (%d samples, %.1f s training)", version, row["samples"], row["train_s"])
