"""Training settings of the policy network (a frozen dataclass, overridable from JSON and flags)."""
from __future__ import annotations

from dataclasses import dataclass

from common import features


@dataclass(frozen=True)
class TrainConfig:
    """Network shape, optimiser and loop of behaviour-cloning training."""

    hidden_units: int = 1024
    """Units in each hidden layer."""
    hidden_layers: int = 2
    """Number of fully connected hidden layers (ReLU after each)."""
    epochs: int = 300
    """Passes over the training split."""
    batch_size: int = 512
    """Samples per optimiser step; each epoch draws a fresh shuffle."""
    lr: float = 1e-3
    """Adam learning rate (at the start, with a schedule)."""
    lr_schedule: str = "constant"
    """``constant``, or ``cosine``: decay per epoch to ``lr * lr_final_fraction`` at the last epoch."""
    lr_final_fraction: float = 0.01
    """Where the cosine schedule ends, as a fraction of ``lr``."""
    weight_decay: float = 0.0
    """Adam L2 weight decay."""
    validation_fraction: float = 0.05
    """Share of the data held out to report a validation loss (whole episodes where there are several)."""
    std_floor: float = 1e-6
    """Smallest state standard deviation used for normalisation (guards constant inputs)."""
    features: str = "path"
    """The network's inputs (common/features.py): ``path``, the 6-d estimate with the path ahead and the
    nearest holes relative to the ball (issue 18: on brio under ``real``, behaviour cloning on one expert
    episode drove 57 % of the path where the estimate alone drove 1 %; docs/learning.md), ``estimate``,
    the method's 6-d estimate alone, or ``relative``, the board-free set (no absolute x, y: its network may
    drive any board and train on several, issue 36), ``relative-walls``, the same with the two nearest
    walls, ``relative-dense``, board-free with a denser path ahead and four holes (the set that drives boards
    its network never saw, issue 36), or ``relative-rays``, those and the free distance to the walls in
    eight directions."""
    seed: int = 0
    """Seed of the weight initialisation, the validation split and the shuffles."""
    device: str = "auto"
    """``auto`` (CUDA when present, else CPU), ``cpu``, ``cuda`` or ``cuda:N``."""

    def __post_init__(self) -> None:
        for name in ("hidden_units", "hidden_layers", "epochs", "batch_size"):
            if getattr(self, name) <= 0:
                raise ValueError(f"train: {name} must be positive, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"train: lr must be positive, got {self.lr}")
        if not self.weight_decay >= 0:
            raise ValueError(f"train: weight_decay must be >= 0, got {self.weight_decay}")
        if not self.std_floor > 0:
            raise ValueError(f"train: std_floor must be positive, got {self.std_floor}")
        if self.features not in features.NAMES:
            raise ValueError(f"train: features {self.features!r} must be one of {list(features.NAMES)}")
        if self.lr_schedule not in ("constant", "cosine"):
            raise ValueError(f"train: lr_schedule {self.lr_schedule!r} must be constant or cosine")
        if not 0.0 < self.lr_final_fraction <= 1.0:
            raise ValueError(f"train: lr_final_fraction must lie in (0, 1], got {self.lr_final_fraction}")
        if not 0.0 <= self.validation_fraction < 1.0:
            raise ValueError(f"train: validation_fraction must lie in [0, 1), got {self.validation_fraction}")

    @property
    def hidden(self) -> tuple[int, ...]:
        """Hidden layer widths."""
        return (self.hidden_units,) * self.hidden_layers


@dataclass(frozen=True)
class LearnerConfig:
    """How the online learner retrains as labelled pairs arrive."""

    increment_samples: int = 1000
    """Retrain each time this many new labelled pairs have arrived since the last training began."""
    first_epochs: int = 30
    """Epochs of the first training (from scratch) on the first increment."""
    epochs: int = 10
    """Epochs of each later training, fine-tuning the previous version on everything gathered so far (a
    textbook DAgger's 10; with the path inputs and the tracked labels, 10 epochs after one expert episode
    drove brio to the goal 4 times in 5, docs/learning.md; 80 made the learner the run's bottleneck)."""
    min_steps: int = 300
    """At least this many optimiser steps per training (small datasets get more epochs)."""
    steps: int | None = 400
    """Optimiser steps of each later training, on batches drawn from everything gathered: an increment costs the
    same at 40,000 pairs as at 2,000, so a fleet's increments, seconds apart, do not pile up behind the learner
    (None: ``epochs`` passes over everything, the textbook's cost, which grows with the data)."""
    validation_rows: int = 4096
    """The validation loss of a training is scored on at most this many held-out rows."""
    renormalise: bool = True
    """Refit the input statistics to all the data at each increment (the network's function is refolded, not lost)."""
    train: TrainConfig = TrainConfig(batch_size=128, validation_fraction=0.05, lr_schedule="cosine", lr_final_fraction=0.05)
    """Optimiser, batch size, device and seed of every training (its ``epochs`` is set per training)."""

    def __post_init__(self) -> None:
        for name in ("increment_samples", "first_epochs", "epochs", "min_steps", "validation_rows"):
            if getattr(self, name) <= 0:
                raise ValueError(f"dagger: {name} must be positive, got {getattr(self, name)}")
        if self.steps is not None and self.steps <= 0:
            raise ValueError(f"dagger: steps must be positive (or null: epochs over everything), got {self.steps}")
