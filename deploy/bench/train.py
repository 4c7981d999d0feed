"""``labyrinth bench train``: training throughput, all measured in one run on the same data.

* ``samples_per_s``: the training loop itself (``learner.train.Trainer.epoch``:
  a fresh shuffle on the device, index batches, Adam steps);
* ``compute_bound_samples_per_s``: the same forward, backward and optimiser
  step repeated on one batch already in place, the loop's ceiling;
* ``naive_samples_per_s``: a plain ``torch.utils.data.DataLoader`` loop over a
  ``TensorDataset`` (per-sample indexing and collation), and ``speedup`` of
  the loop over it;
* ``projected_s_300_epochs_960700``: 300 epochs of the seed's 960,700-sample
  offline set at ``samples_per_s``.
"""
from __future__ import annotations

import argparse
import json
import time

from typing import TYPE_CHECKING

import numpy as np

from common import dataset
from common.modelfile import Architecture
from deploy import options
from learner.config import TrainConfig

if TYPE_CHECKING:
    import torch

    from learner.train import Trainer

SEED_SET = 960_700


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="training throughput of the policy network (JSON)", description=__doc__)
    p.add_argument("--data", nargs="+", metavar="PATH", help="dataset shards (default: random states and commands)")
    p.add_argument("--samples", type=options.positive_int, default=16384, help="samples per measured pass (default: 16384)")
    p.add_argument("--device", default="auto", help="auto (default), cpu, cuda or cuda:N")
    p.add_argument("--batch", type=options.positive_int, default=512, help="batch size (default: 512)")
    p.add_argument("--rounds", type=options.positive_int, default=3, help="interleaved rounds; the best of each is kept (default: 3)")
    p.add_argument("--threads", type=options.positive_int, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    import torch  # torch loads only when benchmarking

    from learner.train import pick_device

    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = TrainConfig(batch_size=args.batch, seed=args.seed, device=args.device)
    device = pick_device(cfg.device)
    states, commands = _data(args)
    x = torch.as_tensor(states, device=device)
    y = torch.as_tensor(commands, device=device)
    trainer = _trainer(cfg, states, device)
    steps = -(-len(x) // cfg.batch_size)
    trainer.epoch(x[: 8 * cfg.batch_size], y[: 8 * cfg.batch_size])  # warm-up: allocations, kernels
    xb, yb = x[: cfg.batch_size].clone(), y[: cfg.batch_size].clone()

    def repeat_one_batch():
        for _ in range(steps):
            trainer.step(xb, yb)

    naive_trainer = _trainer(cfg, states, device)
    rates = {"loop": [], "bound": [], "naive": []}
    for _ in range(args.rounds):  # interleaved, so that load from other processes hits all three alike
        rates["loop"].append(len(x) / _timed(lambda: trainer.epoch(x, y), device))
        rates["bound"].append(steps * cfg.batch_size / _timed(repeat_one_batch, device))
        rates["naive"].append(len(x) / _timed(lambda: _naive_epoch(naive_trainer, states, commands, cfg, device), device))
    loop, bound, naive = (max(rates[k]) for k in ("loop", "bound", "naive"))
    print(json.dumps({
        "samples_per_s": round(loop), "compute_bound_samples_per_s": round(bound),
        "loop_over_bound": round(loop / bound, 3), "naive_samples_per_s": round(naive),
        "speedup": round(loop / naive, 2), "device": str(device),
        "projected_s_300_epochs_960700": round(300 * SEED_SET / loop, 1),
        "samples": len(x), "batch": cfg.batch_size, "rounds": args.rounds, "torch_threads": torch.get_num_threads(),
    }))
    return 0


def _data(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray]:
    if args.data:
        s = dataset.read(args.data)
        reps = -(-args.samples // len(s))
        return np.tile(s.states, (reps, 1))[: args.samples], np.tile(s.commands, (reps, 1))[: args.samples]
    rng = np.random.default_rng(args.seed)
    scale = np.array([0.06, 0.05, 0.04, 0.04, 0.05, 0.04], np.float32)
    states = (rng.standard_normal((args.samples, 6)) * scale).astype(np.float32)
    return states, rng.uniform(-1.5, 1.5, (args.samples, 2)).astype(np.float32)


def _trainer(cfg: TrainConfig, states: np.ndarray, device: "torch.device") -> "Trainer":
    import torch

    from learner.network import PolicyNet, state_statistics
    from learner.train import Trainer

    mean, std = state_statistics(states, cfg.std_floor)
    net = PolicyNet(Architecture(hidden=cfg.hidden), mean, std).initialize(torch.Generator().manual_seed(cfg.seed))
    return Trainer(net, cfg, device=device, generator=torch.Generator(device=device).manual_seed(cfg.seed))


def _naive_epoch(trainer: "Trainer", states, commands, cfg: TrainConfig, device) -> None:
    """The textbook loop: a DataLoader that indexes and collates sample by sample, then copies to the device."""
    import torch
    from torch.utils.data import DataLoader, TensorDataset

    loader = DataLoader(TensorDataset(torch.from_numpy(states), torch.from_numpy(commands)),
                        batch_size=cfg.batch_size, shuffle=True, generator=torch.Generator().manual_seed(cfg.seed))
    for xb, yb in loader:
        loss = trainer.loss_fn(trainer.net(xb.to(device)), yb.to(device))
        trainer.optimizer.zero_grad()
        loss.backward()
        trainer.optimizer.step()
        loss.item()


def _timed(fn, device: "torch.device") -> float:
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)
    t0 = time.perf_counter()
    fn()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return time.perf_counter() - t0
