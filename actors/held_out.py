"""The held-out evaluator (the role ``evaluator``): each new policy version driven for a few episodes, without learning.

It runs on held-out seeds (``EVAL_SEED_BASE`` on, which training episodes
never use), on its own rig, and publishes one :class:`EvalResult` per version
it evaluates. When versions arrive faster than it can evaluate them it skips
to the newest, so the figure it reports is always that of a recent policy::

    evaluator = HeldOutEvaluator(bus, rig, slot, seeds=range(EVAL_SEED_BASE, EVAL_SEED_BASE + 3), reporter=r)
    evaluator.start(); evaluator.run()
"""
from __future__ import annotations

import logging
import threading
import time
from typing import Sequence

import numpy as np

from actors.episode import run_episode
from common.rig import GOAL, Rig
from actors.rig_actor import PolicySlot
from common.wire import metrics as m
from common import wire
from common.wire.bus import MessageBus
from common.heap import release_free_memory
from common.wire.messages import STOP, Control, EvalResult, Weights

log = logging.getLogger(__name__)

ROLE = "evaluator"
EVAL_SEED_BASE = 1_000_000
"""Evaluation episodes use seeds from here on; training episodes count up from their --seed."""


SCREEN_EPISODES = 3
"""Episodes of a version that are always run; the rest only while every one so far reached the goal (a version
that fell on one of its first three is no candidate for the run's end, and its further episodes would take CPU
from the labellers)."""


def eval_seeds(n: int) -> list[int]:
    return list(range(EVAL_SEED_BASE, EVAL_SEED_BASE + n))


class HeldOutEvaluator:
    """Evaluates each new network version on fixed held-out seeds."""

    def __init__(self, bus: MessageBus, rig: Rig, slot: PolicySlot, *, seeds: Sequence[int], reporter: m.Reporter,
                 evaluate_initial: bool = True):
        self.bus, self.rig, self.slot, self.seeds, self.report = bus, rig, slot, list(seeds), reporter
        self.stopping = threading.Event()
        self._new = threading.Event()
        self._samples: dict[int, int] = {slot.version: 0}
        if evaluate_initial:
            self._new.set()
        self._publisher = bus.publisher(bus.keys.eval)
        self.results: list[EvalResult] = []

    def start(self) -> None:
        keys = self.bus.keys
        self.bus.subscribe(keys.weights, wire.Decoder(Weights, where="evaluator weights"), self._on_weights)
        self.bus.subscribe(keys.control, wire.Decoder(Control, where="evaluator control"), self._on_control)
        latest = self.bus.query(keys.weights_latest, wire.Decoder(Weights, where="evaluator query"), timeout_s=2.0)
        if latest is not None:
            self._on_weights(latest)

    def _on_weights(self, message: Weights) -> None:
        if self.slot.take(message, self.report, "evaluator"):
            self._samples[message.version] = message.samples
            self._new.set()

    def stop(self, *, hurry: bool = False) -> None:  # noqa: ARG002 - nothing to drain: it sends nothing
        """End after the current episode."""
        self.stopping.set()

    def _on_control(self, message: Control) -> None:
        if message.command == STOP and message.role in ("*", ROLE, "actor"):
            self.stopping.set()
            self._new.set()

    def run(self) -> list[EvalResult]:
        while not self.stopping.is_set():
            if not self._new.wait(timeout=0.5):
                continue
            self._new.clear()
            if self.stopping.is_set():
                break
            self.slot.swap()
            self.results.append(self.evaluate())
            release_free_memory()
        return self.results

    def evaluate(self) -> EvalResult:
        """Run the current network on the seeds (past SCREEN_EPISODES only while every episode reached the goal)
        and publish the result."""
        version = self.slot.version
        controller = self.slot.current
        outcomes = []
        for seed in self.seeds:
            if self.stopping.is_set() and outcomes:
                break
            if len(outcomes) >= SCREEN_EPISODES and any(r.status != GOAL for r in outcomes):
                break
            outcomes.append(run_episode(self.rig, controller, seed))
        control = np.concatenate([np.asarray(r.control_ms) for r in outcomes]) if outcomes else np.zeros(1)
        result = EvalResult(
            version=version, samples=self._samples.get(version, 0),
            seeds=np.asarray([r.seed for r in outcomes], np.int64),
            distances=np.asarray([r.distance for r in outcomes], np.float64),
            statuses=tuple(r.status for r in outcomes), control_ms=float(control.mean()), time=time.time(),
        )
        self.bus.put(self._publisher, result)
        self.report.gauge(m.EVAL_VERSION, version)
        self.report.gauge(m.EVAL_DISTANCE, result.distance)
        self.report.gauge(m.EVAL_SUCCESS, result.success_rate)
        log.info("evaluator: v%d distance %.3f success %.0f%% over %d episodes", version, result.distance,
                 100 * result.success_rate, len(outcomes))
        return result
