"""``labyrinth bench train``: training throughput, all measured in one run on the same data.

* ``samples_per_s``: the training pass itself (``learner.train.Trainer.epoch``:
  a fresh shuffle on the device, index batches gathered from it, Adam steps);
* ``epoch_samples_per_s``: training samples per second of a whole epoch as
  ``labyrinth train`` runs it, the validation pass over a held-out share
  (``validation_fraction``) included: the CSV log's ``learner/samples_per_s``;
* ``ceiling_samples_per_s``: the same forward, backward and Adam steps on the
  same data already on the device, in order, each batch a contiguous slice
  (no shuffle, no gather): what the loop would reach if batching cost nothing;
  ``loop_over_ceiling`` is the share of it the loop reaches;
* ``naive_samples_per_s``: a reasonable ``torch.utils.data.DataLoader`` loop
  (a batched random sampler over a ``TensorDataset``, batches copied to the
  device, no per-step ``.item()``), and ``speedup`` of the loop over it;
* ``projected_s_300_epochs_960700``: 300 epochs of the seed's 960,700-sample
  offline set at ``epoch_samples_per_s``, validation included.

The four are interleaved over ``--rounds``, the best round of each kept.
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from common.files import dataset
from common.files.modelfile import Architecture
from deploy.errors import UsageError
from deploy.options import non_negative_int, positive_int
from learner.config import TrainConfig

if TYPE_CHECKING:
    import torch

    from learner.train import Trainer

SEED_SET = 960_700


@dataclass(frozen=True)
class TrainBenchOptions:
    """Everything ``labyrinth bench train`` is told."""

    data: tuple[str, ...] = ()
    """Dataset shards (empty: random states and commands)."""
    samples: int = 16384
    """Training samples per measured pass."""
    device: str = TrainConfig().device
    """Training device, as ``TrainConfig.device``."""
    batch: int = TrainConfig().batch_size
    """Batch size."""
    rounds: int = 3
    """Interleaved rounds; the best of each measurement is kept."""
    threads: int | None = None
    """Torch CPU threads (None: torch's choice)."""
    seed: int = 0
    """Seed of the data, the weights and the shuffles."""

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "TrainBenchOptions":
        return cls(data=tuple(args.data or ()), samples=args.samples, device=args.device, batch=args.batch,
                   rounds=args.rounds, threads=args.threads, seed=args.seed)


def register(sub: argparse._SubParsersAction) -> None:
    d = TrainBenchOptions()
    p = sub.add_parser("train", help="training throughput of the policy network (JSON)", description=__doc__)
    p.add_argument("--data", nargs="+", metavar="PATH", help="dataset shards (default: random states and commands)")
    p.add_argument("--samples", type=positive_int, default=d.samples, help=f"training samples per measured pass (default: {d.samples})")
    p.add_argument("--device", default=d.device, help=f"auto, cpu, cuda or cuda:N (default: {d.device})")
    p.add_argument("--batch", type=positive_int, default=d.batch, help=f"batch size (default: {d.batch})")
    p.add_argument("--rounds", type=positive_int, default=d.rounds,
                   help=f"interleaved rounds; the best of each is kept (default: {d.rounds})")
    p.add_argument("--threads", type=positive_int, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--seed", type=non_negative_int, default=d.seed,
                   help=f"seed of the data, the weights and the shuffles (default: {d.seed})")
    p.set_defaults(handler=lambda args: main(TrainBenchOptions.from_args(args)))


def main(args: TrainBenchOptions) -> int:
    import torch  # torch loads only when benchmarking
    from torch.utils.data import TensorDataset

    from learner.train import TrainingError, pick_device

    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = TrainConfig(batch_size=args.batch, seed=args.seed, device=args.device)
    try:
        device = pick_device(cfg.device)
    except TrainingError as exc:
        raise UsageError(str(exc)) from None
    n_val = int(round(args.samples * cfg.validation_fraction / (1 - cfg.validation_fraction)))
    states, commands = _data(args.data, args.samples + n_val, args.seed)
    x = torch.as_tensor(states[: args.samples], device=device)
    y = torch.as_tensor(commands[: args.samples], device=device)
    x_val = torch.as_tensor(states[args.samples :], device=device)
    y_val = torch.as_tensor(commands[args.samples :], device=device)
    trainer = _trainer(cfg, states, device)
    size = cfg.batch_size
    trainer.epoch(x[: 8 * size], y[: 8 * size])  # warm-up: allocations, kernels

    def ceiling():
        trainer.net.train()
        total = torch.zeros((), device=device)
        for start in range(0, len(x), size):
            xb, yb = x[start : start + size], y[start : start + size]
            total += trainer.step(xb, yb) * len(xb)
        float(total)  # the loop's one read-back per epoch

    def epoch():
        trainer.epoch(x, y)
        trainer.evaluate(x_val, y_val)

    naive_trainer = _trainer(cfg, states, device)
    cpu_data = TensorDataset(torch.from_numpy(states[: args.samples]), torch.from_numpy(commands[: args.samples]))
    rates = {"loop": [], "epoch": [], "ceiling": [], "naive": []}
    for _ in range(args.rounds):  # interleaved, so that load from other processes hits all alike
        rates["loop"].append(len(x) / _timed(lambda: trainer.epoch(x, y), device))
        rates["epoch"].append(len(x) / _timed(epoch, device))
        rates["ceiling"].append(len(x) / _timed(ceiling, device))
        rates["naive"].append(len(x) / _timed(lambda: _naive_epoch(naive_trainer, cpu_data, cfg, device), device))
    loop, per_epoch, top, naive = (max(rates[k]) for k in ("loop", "epoch", "ceiling", "naive"))
    train_share = 1 - cfg.validation_fraction
    print(json.dumps({
        "samples_per_s": round(loop), "epoch_samples_per_s": round(per_epoch), "ceiling_samples_per_s": round(top),
        "loop_over_ceiling": round(loop / top, 3), "naive_samples_per_s": round(naive),
        "speedup": round(loop / naive, 2), "device": str(device),
        "projected_s_300_epochs_960700": round(300 * SEED_SET * train_share / per_epoch, 1),
        "samples": len(x), "validation_samples": len(x_val), "batch": size, "rounds": args.rounds,
        "torch_threads": torch.get_num_threads(),
    }))
    return 0


def _data(paths: tuple[str, ...], n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    if paths:
        s = dataset.read(paths)
        s = s.take(s.trainable)
        reps = -(-n // len(s))
        return np.tile(s.states, (reps, 1))[:n], np.tile(s.commands, (reps, 1))[:n]
    rng = np.random.default_rng(seed)
    scale = np.array([0.06, 0.05, 0.04, 0.04, 0.05, 0.04], np.float32)
    states = (rng.standard_normal((n, 6)) * scale).astype(np.float32)
    return states, rng.uniform(-1.5, 1.5, (n, 2)).astype(np.float32)


def _trainer(cfg: TrainConfig, states: np.ndarray, device: "torch.device") -> "Trainer":
    import torch

    from learner.network import PolicyNet, state_statistics
    from learner.train import Trainer

    mean, std = state_statistics(states, cfg.std_floor)
    net = PolicyNet(Architecture(hidden=cfg.hidden), mean, std).initialize(torch.Generator().manual_seed(cfg.seed))
    return Trainer(net, cfg, device=device, generator=torch.Generator(device=device).manual_seed(cfg.seed))


def _naive_epoch(trainer: "Trainer", data, cfg: TrainConfig, device) -> None:
    """A reasonable DataLoader loop: whole batches drawn by a batched random sampler from CPU tensors,
    copied to the device, one optimiser step each, the loss never read back per step."""
    import torch
    from torch.utils.data import BatchSampler, DataLoader, RandomSampler

    sampler = BatchSampler(RandomSampler(data, generator=torch.Generator().manual_seed(cfg.seed)), cfg.batch_size, drop_last=False)
    trainer.net.train()
    total = torch.zeros((), device=device)
    for xb, yb in DataLoader(data, sampler=sampler, batch_size=None):
        total += trainer.step(xb.to(device, non_blocking=True), yb.to(device, non_blocking=True))
    float(total)


def _timed(fn, device: "torch.device") -> float:
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)
    t0 = time.perf_counter()
    fn()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return time.perf_counter() - t0
