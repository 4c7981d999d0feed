"""The values a finished online run reports, frozen, a doc line under each field.

:class:`Recipe`: what the network learns from and how, derived from the configs the roles are handed
(:attr:`deploy.online_run.DaggerOptions.recipe`), for the run's summary.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from actors.rig_actor import ActorConfig
    from learner.config import LearnerConfig


@dataclass(frozen=True)
class Recipe:
    """What the network learns from and how, as the roles run it (issue 18's study names each of these)."""

    features: str
    """The network's inputs (``train --features``)."""
    label: str
    """What a label is: the tracked expert's command along its plan, or the plan's first command."""
    beta: float
    """The share of steps the expert drives at first."""
    beta_rounds: int
    """Versions over which beta falls linearly to 0 (0: it decays by ``beta_decay`` instead)."""
    beta_decay: float
    """Beta's factor per version when ``beta_rounds`` is 0."""
    label_every: int
    """Every n-th visited state is labelled."""
    increment: int
    """New labelled samples per retraining."""
    first_epochs: int
    """Epochs of the first training."""
    epochs: int
    """Epochs of each later retraining."""
    min_steps: int
    """Optimiser steps a retraining takes at least."""
    batch_size: int
    """Samples per optimiser step."""
    lr: float
    """Adam's learning rate at the start of each training."""
    lr_schedule: str
    """How the learning rate runs within a training."""

    @classmethod
    def of(cls, actor: ActorConfig, learner: LearnerConfig) -> Recipe:
        """The recipe of a run whose actor and learner are handed these configs (and whose labellers run the
        default expert)."""
        from labeler.config import ExpertConfig

        delay = ExpertConfig().plan_delay_steps
        train = learner.train
        return cls(features=train.features,
                   label=f"tracker along the plan of {delay} steps before" if delay else "the plan's first command",
                   beta=actor.beta, beta_rounds=actor.beta_rounds, beta_decay=actor.beta_decay,
                   label_every=actor.label_every, increment=learner.increment_samples, first_epochs=learner.first_epochs,
                   epochs=learner.epochs, min_steps=learner.min_steps, batch_size=train.batch_size, lr=train.lr,
                   lr_schedule=train.lr_schedule)
