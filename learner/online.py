"""The online learner: aggregate every labelled pair, retrain on all of it every increment.

Each later training is a bounded number of optimiser steps (``LearnerConfig.steps``) on batches drawn from
everything gathered, so that an increment costs the same however much has been gathered; ``steps: null``
trains ``epochs`` passes over everything instead, whose cost grows with the data.

``OnlineLearner`` is a :class:`common.roles.Learner`::

    learner = OnlineLearner(LearnerConfig(), board="brio")
    learner.add(samples)                 # any number of times
    if learner.due():
        policy = learner.train()         # version 1, 2, ...

The first training starts from scratch; each later one fine-tunes the
previous version on everything gathered so far, with the input statistics
refitted to the grown dataset (the network refolded so that it computes the
same function before training goes on).
"""
from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import replace

from common.files.dataset import Samples, concat
from common.layout import Layout
from common.files.modelfile import PolicyWeights
from common.roles import Learner
from learner.config import LearnerConfig
from learner.train import TrainResult, fit

log = logging.getLogger(__name__)


class OnlineLearner(Learner):
    """Aggregates labelled pairs; retrains every ``increment_samples`` new ones."""

    def __init__(self, config: LearnerConfig, *, board: str, init: PolicyWeights | None = None,
                 layout: Layout | None = None):
        self.config = config
        self.board = board
        self.layout = layout
        """The board's layout, for networks that see the path and the holes (``train.features: path``)."""
        self._latest = init
        self.version = init.meta.policy_version if init is not None else 0
        self._parts: list[Samples] = []
        self._count = 0
        self._at_last_training = 0
        self._lock = threading.Lock()
        self.last_result: TrainResult | None = None
        self.last_train_s = 0.0

    def add(self, samples: Samples) -> None:
        usable = samples.take(samples.trainable)
        if len(usable) == 0:
            return
        with self._lock:
            self._parts.append(usable)
            self._count += len(usable)

    @property
    def size(self) -> int:
        """Trainable pairs gathered so far."""
        return self._count

    @property
    def since_training(self) -> int:
        return self._count - self._at_last_training

    def due(self) -> bool:
        return self.since_training >= self.config.increment_samples

    def train(self, stop=None) -> PolicyWeights:
        with self._lock:
            data = concat(self._parts)
            self._parts = [data]
            self._at_last_training = len(data)
        c = self.config
        epochs = c.first_epochs if self._latest is None else c.epochs
        steps_per_epoch = max(1, math.ceil(len(data) * (1 - c.train.validation_fraction) / c.train.batch_size))
        epochs = max(epochs, math.ceil(c.min_steps / steps_per_epoch))
        bounded = c.steps if self._latest is not None and c.steps is not None else None
        cfg = replace(c.train, epochs=epochs, seed=c.train.seed + self.version)
        t0 = time.perf_counter()
        result = fit(data, cfg, board=self.board, init=self._latest, policy_version=self.version + 1,
                     progress=False, renormalise=c.renormalise, stop=stop, layout=self.layout, steps=bounded,
                     validation_rows=c.validation_rows)
        self.last_train_s = time.perf_counter() - t0
        policy = result.policy
        training = dict(policy.meta.training, train_s=self.last_train_s)
        policy = replace(policy, meta=replace(policy.meta, training=training))
        self.last_result = result
        self._latest = policy
        self.version = policy.meta.policy_version
        log.info("learner: v%d on %d samples, %s in %.1f s, loss %.4g, val %.4g", self.version, len(data),
                 f"{bounded} steps" if bounded else f"{epochs} epochs", self.last_train_s, result.train_loss,
                 result.val_loss)
        return policy

    def latest(self) -> PolicyWeights | None:
        return self._latest

    def restore(self, samples: Samples | None, latest: PolicyWeights | None) -> None:
        """Hold ``samples`` (a stopped learner's stored pairs) and go on from ``latest`` (its newest weights): the
        next version is the one after it, due once ``increment_samples`` pairs have come beyond those it saw."""
        if samples is not None:
            self.add(samples)
        if latest is not None:
            self._latest = latest
            self.version = latest.meta.policy_version
            with self._lock:
                self._at_last_training = min(self._count, latest.meta.dataset_size)
