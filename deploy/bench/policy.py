"""``labyrinth bench policy``: time per control of the network at batch size 1, on one core.

The process is pinned to one core, BLAS and torch run one thread. Each
inference path evaluates a control loop's state sequence (the estimates of a
baseline episode on the board, or ``--data`` shards in order), ``--repeats``
times, one call per control, timed one by one.

* ``numpy_us``, ``torch_us``: ``{median, p99}`` microseconds of the fastest
  float32 numpy path and of the torch path;
* ``best_us``: the median of the faster of the two, the one the actor uses;
* ``paths``: every path measured, with its largest deviation from the trained
  torch model (``max_abs_err``) over the states.
"""
from __future__ import annotations

import argparse
import json
import os

import numpy as np

from actors.baseline import BaselineController
from actors.collect import collect
from actors.policy import EVALUATORS, time_evaluator
from actors.rig import SimRig
from actors.threads import limit_blas_threads
from common import dataset, layout as layouts, modelfile
from common.modelfile import Architecture, ModelMeta
from deploy import options

NUMPY_PATHS = ("numpy", "numpy-incremental")
TORCH_PATHS = ("torch",)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("policy", help="batch-1 inference time of the network (one core)", description=__doc__)
    p.add_argument("--model", metavar="MODEL", help="model file (default: an untrained network of the default shape)")
    p.add_argument("--layout", help="board whose baseline episode gives the states (default: the model's board, or test)")
    p.add_argument("--data", nargs="+", metavar="PATH", help="take the state sequence from these shards instead")
    p.add_argument("--states", type=options.positive_int, default=2000, help="controls per repeat (default: 2000)")
    p.add_argument("--repeats", type=options.positive_int, default=3, help="passes over the states (default: 3)")
    p.add_argument("--core", type=int, help="CPU to pin to (default: the first one allowed)")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    import torch  # torch loads only when benchmarking

    from learner.network import PolicyNet, state_statistics

    core = args.core if args.core is not None else min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {core})
    torch.set_num_threads(1)
    limit_blas_threads(1)
    policy = modelfile.load(args.model) if args.model else None
    board = args.layout or (policy.meta.board if policy else "test")
    states = _states(args, board)[: args.states]
    if policy is None:
        mean, std = state_statistics(states, 1e-6)
        net = PolicyNet(Architecture(), mean, std).initialize(torch.Generator().manual_seed(0))
        policy = net.to_weights(ModelMeta(board=board, dataset_size=0))
    reference = _reference(policy, states)
    paths = {}
    for name in (*NUMPY_PATHS, *TORCH_PATHS):
        evaluator = EVALUATORS[name](policy)
        err = max(float(np.abs(evaluator(s) - r).max()) for s, r in zip(states, reference))
        us = time_evaluator(evaluator, states, repeats=args.repeats)
        paths[name] = {"median": _r(np.median(us)), "p99": _r(np.percentile(us, 99)), "max_abs_err": float(f"{err:.3g}")}
    best_numpy = min(NUMPY_PATHS, key=lambda n: paths[n]["median"])
    best_torch = min(TORCH_PATHS, key=lambda n: paths[n]["median"])
    best = min((best_numpy, best_torch), key=lambda n: paths[n]["median"])
    pick = lambda n: {"median": paths[n]["median"], "p99": paths[n]["p99"]}  # noqa: E731
    print(json.dumps({
        "numpy_us": pick(best_numpy), "torch_us": pick(best_torch), "best_us": paths[best]["median"],
        "best": best, "numpy_path": best_numpy, "paths": paths,
        "core": core, "states": len(states), "repeats": args.repeats, "board": board,
        "model": args.model or "untrained",
    }))
    return 0


def _states(args: argparse.Namespace, board: str) -> np.ndarray:
    if args.data:
        return dataset.read(args.data).states
    lay = layouts.load(board)
    rig = SimRig(lay)
    expert = BaselineController(lay, rig.config.model)
    sink = _Sink()
    collect(rig, driver=expert, labeller=expert, seeds=range(max(1, args.states // 600 + 1)), writer=sink)
    return dataset.concat(sink.parts).states


class _Sink:
    """Collects samples in memory (the bench writes no shards)."""

    def __init__(self):
        self.parts = []

    def append(self, samples):
        self.parts.append(samples)


def _reference(policy, states: np.ndarray) -> np.ndarray:
    import torch

    from learner.network import PolicyNet

    net = PolicyNet.from_weights(policy).eval()
    with torch.inference_mode():
        return net(torch.from_numpy(np.ascontiguousarray(states, np.float32))).numpy()


def _r(x: float) -> float:
    return round(float(x), 1)
