"""Behaviour-cloning training of the policy network.

The whole dataset lives on the training device; each epoch draws a fresh
permutation there and slices it into index batches, so no Python runs per
sample::

    trainer = Trainer(net, config, device=device, generator=generator)
    for epoch in range(config.epochs):
        loss = trainer.epoch(x_train, y_train)      # shuffled batches, Adam steps
        val = trainer.evaluate(x_val, y_val)

:func:`fit` trains on one board's samples, or on several boards' (:class:`BoardSamples`), each sample's inputs
computed with its own board; only a board-free input set (``relative``) trains over several boards.
"""
from __future__ import annotations

import csv
import logging
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from common import features as feature_sets
from common.files.dataset import Samples, concat
from common.features import Features
from common.layout import Layout
from common.files.modelfile import Architecture, ModelMeta, PolicyWeights
from learner.config import TrainConfig
from learner.network import PolicyNet, renormalised, state_statistics

log = logging.getLogger(__name__)

LOG_FIELDS = ("epoch", "learner/loss", "learner/val_loss", "learner/samples_per_s", "learner/epoch_s",
              "learner/train_s", "learner/val_s")
"""Columns of the per-epoch CSV log: the mean training and validation losses; training
samples per second of the whole epoch, its validation pass included; the epoch's wall
time (s) and its two parts, the training pass and the validation pass."""


class TrainingError(ValueError):
    """Training cannot go on with this data or these settings; the message says what to change."""


EVAL_CHUNK = 4096
"""Rows per forward pass of :meth:`Trainer.evaluate`. Its activations are chunk x 1024 float32 per hidden layer:
32 MB at 4096 rows, where 65,536 rows took 537 MB, and a learner's validation pass grew with its data to that."""


def pick_device(name: str) -> torch.device:
    """``auto`` is CUDA when a GPU is present and the CPU otherwise."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise TrainingError(f"train: unknown device {name!r}; use auto, cpu, cuda or cuda:N") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise TrainingError(f"train: device {name!r} asked for, but torch sees no CUDA GPU; use --device cpu or auto")
    return device


class Trainer:
    """Adam on MSE over index batches of tensors already on ``device``."""

    def __init__(self, net: PolicyNet, config: TrainConfig, *, device: torch.device, generator: torch.Generator):
        self.net = net.to(device)
        self.config = config
        self.device = device
        self.generator = generator
        self.optimizer = torch.optim.Adam(
            net.parameters(), lr=config.lr, weight_decay=config.weight_decay, fused=True
        )
        self.loss_fn = nn.MSELoss()

    def set_lr(self, lr: float) -> None:
        for group in self.optimizer.param_groups:
            group["lr"] = lr

    def step(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        """One forward, backward and optimiser step; the loss stays on the device."""
        loss = self.loss_fn(self.net(states), commands)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return loss.detach()

    def sampled(self, states: torch.Tensor, commands: torch.Tensor, steps: int, lr: Callable[[int], float]) -> float:
        """``steps`` optimiser steps on batches drawn uniformly from the whole set (with replacement), the learning
        rate ``lr(step)``; the mean training loss. Its cost does not grow with the set."""
        self.net.train()
        n, size = len(states), min(self.config.batch_size, len(states))
        total = torch.zeros((), device=self.device)
        for step in range(steps):
            self.set_lr(lr(step))
            index = torch.randint(n, (size,), device=self.device, generator=self.generator)
            total += self.step(states.index_select(0, index), commands.index_select(0, index))
        return float(total) / max(steps, 1)

    def epoch(self, states: torch.Tensor, commands: torch.Tensor) -> float:
        """One pass over a fresh shuffle in batches of ``batch_size``; the mean training loss."""
        self.net.train()
        n, size = len(states), self.config.batch_size
        order = torch.randperm(n, device=self.device, generator=self.generator)
        total = torch.zeros((), device=self.device)
        for start in range(0, n, size):
            index = order[start : start + size]
            total += self.step(states.index_select(0, index), commands.index_select(0, index)) * len(index)
        return float(total) / n

    @torch.no_grad()
    def evaluate(self, states: torch.Tensor, commands: torch.Tensor, chunk: int = EVAL_CHUNK) -> float:
        """Mean MSE over a set, in chunks without gradients (nan for an empty set)."""
        if len(states) == 0:
            return float("nan")
        self.net.eval()
        total = torch.zeros((), device=self.device)
        for start in range(0, len(states), chunk):
            pred = self.net(states[start : start + chunk])
            total += ((pred - commands[start : start + chunk]) ** 2).mean(dim=1).sum()
        return float(total) / len(states)


def learning_rate(config: TrainConfig, epoch: int, of: int | None = None) -> float:
    """The learning rate of ``epoch`` (of ``of``, default the config's epochs; or of a training's steps) under the
    config's schedule."""
    last = (config.epochs if of is None else of) - 1
    if config.lr_schedule == "constant" or last <= 0:
        return config.lr
    low = config.lr * config.lr_final_fraction
    return low + (config.lr - low) * 0.5 * (1.0 + math.cos(math.pi * epoch / last))


@dataclass(frozen=True)
class TrainResult:
    """The trained policy and how training went."""

    policy: PolicyWeights
    train_loss: float
    val_loss: float
    history: tuple[dict, ...]
    """One row per epoch with the LOG_FIELDS."""
    device: str


@dataclass(frozen=True)
class BoardSamples:
    """One board's labelled samples, for training over several boards."""

    board: str
    """The board's name, as its shards name it."""
    samples: Samples
    layout: Layout | None = None
    """Its layout (None: the built-in board called ``board``)."""


def board_inputs(parts: Sequence[BoardSamples], name: str) -> tuple[Samples, np.ndarray, dict[str, int]]:
    """The usable samples of every board, one after the other, their (n, dim) inputs, each computed with its
    own board's layout, and the usable samples per board; several boards need a board-free input set."""
    boards = [p.board for p in parts]
    if len(set(boards)) != len(boards):
        raise TrainingError(f"train: boards {boards} are named twice; merge each board's samples into one part")
    if len(parts) > 1 and not feature_sets.board_free(name):
        raise TrainingError(f"train: the {name!r} input set holds each board's absolute coordinates, so one network "
                            f"cannot learn boards {boards} on it; train with --features {feature_sets.RELATIVE} (the "
                            "board-free inputs), or on one board's data")
    kept, inputs = [], []
    for part in parts:
        samples = part.samples
        usable = samples.trainable
        if not usable.all():
            log.info("train: %d of %d samples of %s have no label (solver none) and are not trained on",
                     int((~usable).sum()), len(samples), part.board)
            samples = samples.take(usable)
        try:
            features = Features(part.layout, name, board=part.board)
        except ValueError as exc:
            raise TrainingError(f"train: {exc}") from None
        kept.append(samples)
        inputs.append(features.batch(samples.states, samples.waypoint))
    rows = {b: len(k) for b, k in zip(boards, kept)}
    return concat(kept), np.concatenate(inputs), rows


def split(samples: Samples, fraction: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Training and validation row indices; whole episodes are held out when there are several."""
    n = len(samples)
    if fraction <= 0 or n < 2:
        return np.arange(n), np.zeros(0, np.int64)
    episodes = np.unique(samples.episode)
    if len(episodes) >= 2:
        held = rng.choice(episodes, size=max(1, int(round(fraction * len(episodes)))), replace=False)
        is_val = np.isin(samples.episode, held)
    else:
        is_val = np.zeros(n, bool)
        is_val[rng.choice(n, size=max(1, int(round(fraction * n))), replace=False)] = True
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def fit(
    samples: Samples | Sequence[BoardSamples],
    config: TrainConfig,
    *,
    board: str | None = None,
    init: PolicyWeights | None = None,
    policy_version: int | None = None,
    log_path: str | Path | None = None,
    progress: bool = True,
    renormalise: bool = False,
    stop: Callable[[], bool] | None = None,
    layout: Layout | None = None,
    steps: int | None = None,
    validation_rows: int | None = None,
) -> TrainResult:
    """Train from scratch (statistics from the training split) or fine-tune ``init``.

    ``steps`` trains that many optimiser steps on batches drawn from the whole training split instead of
    ``config.epochs`` passes over it (the online learner's bounded increment: its cost stays flat as the data
    grow), and ``validation_rows`` scores the validation loss on at most that many rows.

    A fine-tuned network keeps ``init``'s input statistics, or with
    ``renormalise`` takes the training split's, its first layer refolded so
    that it computes the same function before training goes on
    (:func:`learner.network.renormalised`). ``stop`` is asked after every
    epoch; training ends early when it says so. The ``path`` and ``relative``
    input sets (``config.features``) need the board's ``layout`` (default:
    the built-in board called ``board``).

    ``samples`` is one board's (``board``, ``layout``), or a sequence of :class:`BoardSamples`, each board's
    inputs computed with its own layout (several boards: a board-free input set only). The model records the
    boards (``ModelMeta.boards``, and ``board`` their names joined by ``+``).
    """
    if isinstance(samples, Samples):
        if board is None:
            raise TypeError("fit: name the samples' board (board=...)")
        parts: Sequence[BoardSamples] = (BoardSamples(board, samples, layout),)
    else:
        parts = tuple(samples)
        if not parts:
            raise TrainingError("train: no board's samples to train on")
    boards = tuple(p.board for p in parts)
    board = "+".join(boards)
    samples, states, rows = board_inputs(parts, config.features)
    if len(samples) == 0:
        raise TrainingError("train: the dataset holds no labelled samples (every row is unlabelled or non-finite); "
                            "collect with a labeller that answers, e.g. `labyrinth collect --controller mpc`")
    device = pick_device(config.device)
    rng = np.random.default_rng(config.seed)
    generator = torch.Generator(device=device).manual_seed(config.seed)
    train_idx, val_idx = split(samples, config.validation_fraction, rng)
    commands = samples.commands
    architecture = Architecture(inputs=states.shape[1], hidden=config.hidden, features=config.features)
    if init is None:
        mean, std = state_statistics(states[train_idx], config.std_floor)
        net = PolicyNet(architecture, mean, std).initialize(torch.Generator().manual_seed(config.seed))
    else:
        if init.architecture != architecture:
            raise TrainingError(f"train: --init model has architecture {init.architecture}, the config asks for "
                                f"{architecture}; set hidden_units and hidden_layers to the model's")
        if renormalise:
            mean, std = state_statistics(states[train_idx], config.std_floor)
            init = renormalised(init, mean, std)
        net = PolicyNet.from_weights(init)
    trainer = Trainer(net, config, device=device, generator=generator)
    on_device = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32, device=device)  # noqa: E731
    if validation_rows is not None and len(val_idx) > validation_rows:
        val_idx = np.sort(rng.choice(val_idx, size=validation_rows, replace=False))
    x_train, y_train = on_device(states[train_idx]), on_device(commands[train_idx])
    x_val, y_val = on_device(states[val_idx]), on_device(commands[val_idx])
    history = []
    if steps is not None:  # one bounded pass of sampled batches
        t0 = time.perf_counter()
        train_loss = trainer.sampled(x_train, y_train, steps, lambda step: learning_rate(config, step, of=steps))
        t1 = time.perf_counter()
        val_loss = trainer.evaluate(x_val, y_val)
        t2 = time.perf_counter()
        _check_finite(0, train_loss, val_loss, len(x_val), config)
        history.append(dict(zip(LOG_FIELDS, (0, train_loss, val_loss, steps * config.batch_size / (t2 - t0), t2 - t0,
                                             t1 - t0, t2 - t1))))
        return _result(trainer, config, samples, init, policy_version, train_loss, val_loss, train_idx, val_idx, history,
                       device, rows, steps=steps)
    writer, log_file = _csv_log(log_path)
    bar = tqdm(range(config.epochs), desc=f"train {board}", unit="epoch", file=sys.stderr,
               disable=not (progress and sys.stderr.isatty()))
    train_loss = val_loss = float("nan")
    try:
        for epoch in bar:
            t0 = time.perf_counter()
            trainer.set_lr(learning_rate(config, epoch))
            train_loss = trainer.epoch(x_train, y_train)
            t1 = time.perf_counter()
            val_loss = trainer.evaluate(x_val, y_val)
            t2 = time.perf_counter()
            _check_finite(epoch, train_loss, val_loss, len(x_val), config)
            row = dict(zip(LOG_FIELDS, (epoch, train_loss, val_loss, len(x_train) / (t2 - t0), t2 - t0, t1 - t0, t2 - t1)))
            history.append(row)
            if writer:
                writer.writerow(row)
                log_file.flush()
            bar.set_postfix(loss=f"{train_loss:.3g}", val=f"{val_loss:.3g}")
            log.debug("epoch %d: loss %.4g, val_loss %.4g, %.2f s", epoch, train_loss, val_loss, t2 - t0)
            if stop is not None and stop():
                log.info("train: stopped after %d epochs", epoch + 1)
                break
    finally:
        if log_file:
            log_file.close()
    return _result(trainer, config, samples, init, policy_version, train_loss, val_loss, train_idx, val_idx, history,
                   device, rows)


def _result(trainer, config, samples, init, policy_version, train_loss, val_loss, train_idx, val_idx, history, device,
            rows: dict[str, int], steps: int | None = None) -> TrainResult:
    version = policy_version if policy_version is not None else (init.meta.policy_version + 1 if init else 0)
    training = dict(asdict(config), train_loss=train_loss, val_loss=val_loss, train_samples=len(train_idx),
                    val_samples=len(val_idx), device=str(device), fine_tuned=init is not None,
                    teachers=samples.teacher_counts())
    if steps is not None:
        training["steps"] = steps
    boards = tuple(rows)
    if len(boards) > 1:
        training["samples_per_board"] = rows
    meta = ModelMeta(board="+".join(boards), dataset_size=len(samples), policy_version=version, training=training,
                     boards=boards if len(boards) > 1 else ())
    return TrainResult(trainer.net.to_weights(meta), train_loss, val_loss, tuple(history), str(device))


def _check_finite(epoch: int, train_loss: float, val_loss: float, n_val: int, config: TrainConfig) -> None:
    """Stop rather than go on from (and save) weights that a non-finite loss has broken."""
    bad = [f"{name} {value}" for name, value, counted in (("training loss", train_loss, True),
                                                          ("validation loss", val_loss, n_val > 0))
           if counted and not math.isfinite(value)]
    if bad:
        raise TrainingError(
            f"train: non-finite {' and '.join(bad)} in epoch {epoch} (the data are finite: unlabelled and non-finite "
            f"rows are left out); the weights diverged or the labels overflow float32: lower lr (now {config.lr:g}) "
            "or check the commands' scale")


def _csv_log(path: str | Path | None):
    if path is None:
        return None, None
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    f = open(path, "w", newline="")
    writer = csv.DictWriter(f, fieldnames=LOG_FIELDS)
    writer.writeheader()
    return writer, f
