"""``labyrinth bench learner``: the online learner's time per increment as its data grow, bounded and textbook.

For each dataset size of ``--sizes`` (pairs gathered), the learner (:class:`learner.online.OnlineLearner`,
fine-tuning the network of the first increment with the input statistics refitted, as online) trains one
increment, timed, twice: with its bounded increment (``LearnerConfig.steps`` optimiser steps on batches drawn from
everything) and with the textbook's (``steps: null``: ``epochs`` passes over everything). It prints
``train_s`` per size for each and ``flat_ratio``: the largest size's time over the smallest's (the target for the
bounded increment: 2 or less). The data are the shards of ``--data`` (a run's ``data/``), repeated if there are
too few, or states drawn along the board's path.
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np

from deploy import options
from deploy.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("learner", help="the online learner's time per increment from 1,000 to 40,000 pairs",
                       description=__doc__)
    options.add_layout(p)
    p.add_argument("--sizes", default="1000,2000,5000,10000,20000,40000", help="pairs gathered, comma-separated")
    p.add_argument("--data", action="append", metavar="DIR", help="dataset shards to train on (default: drawn states)")
    p.add_argument("--threads", type=options.positive_int, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--textbook-max", type=options.positive_int, default=40000,
                   help="the largest size the textbook increment is timed at (it grows with the data; default: 40000)")
    p.add_argument("--json", action="store_true", help="print JSON only")
    p.set_defaults(handler=main)


def _drawn(board, n: int, rng: np.random.Generator):
    from common.files.dataset import Samples
    from common.geometry import BoardGeometry

    geometry = BoardGeometry(board)
    arc = rng.uniform(0, geometry.length, n)
    pos = geometry.point_at(arc) + rng.normal(0, 0.004, (n, 2))
    states = np.concatenate([pos, rng.normal(0, 0.05, (n, 2)), rng.normal(0, 0.01, (n, 2))], axis=1).astype(np.float32)
    waypoints = np.clip(np.searchsorted(board.cumulative_length, arc, side="right") - 1, 0, len(board.waypoints) - 1)
    commands = rng.normal(0, 0.2, (n, 2)).astype(np.float32)
    return Samples.build(states, commands, episode=np.arange(n) // 200, step=(np.arange(n) % 200).astype(np.int32),
                         source="online", solver=["nmpc"] * n, status=["ok"] * n, solve_ms=np.ones(n, np.float32),
                         warm=np.ones(n, bool), policy_version=0, state_id=np.arange(n),
                         waypoint=waypoints.astype(np.int32))


def main(args: argparse.Namespace) -> int:
    import torch

    from common.files import dataset
    from common.files.dataset import concat
    from learner.config import LearnerConfig
    from learner.online import OnlineLearner

    try:
        sizes = sorted({int(v) for v in args.sizes.split(",") if v.strip()})
    except ValueError:
        sizes = []
    if not sizes or sizes[0] < 100:
        raise UsageError(f"--sizes {args.sizes!r}: give pair counts such as 1000,2000,5000 (each at least 100)")
    if args.threads:
        torch.set_num_threads(args.threads)
    board = options.load_layout(args)
    rng = np.random.default_rng(0)
    if args.data:
        pool = dataset.read(args.data)
        pool = pool.take(pool.trainable)
        reps = -(-sizes[-1] // len(pool))
        pool = concat([pool] * reps) if reps > 1 else pool
    else:
        pool = _drawn(board, sizes[-1], rng)
    out = {"layout": board.name, "sizes": sizes, "threads": torch.get_num_threads(), "bounded": {}, "textbook": {}}
    base = LearnerConfig()
    for name, config in (("bounded", base), ("textbook", replace(base, steps=None))):
        first = OnlineLearner(config, board=board.name, layout=board)
        first.add(pool.take(np.arange(sizes[0])))
        init = first.train()  # the first increment, from scratch: what every later one fine-tunes
        for n in sizes:
            if name == "textbook" and n > args.textbook_max:
                continue
            learner = OnlineLearner(config, board=board.name, init=init, layout=board)
            learner.add(pool.take(np.arange(n)))
            t0 = time.perf_counter()
            learner.train()
            out[name][n] = round(time.perf_counter() - t0, 2)
            if not args.json:
                print(f"{name:>8} {n:>7} pairs: {out[name][n]:.2f} s", flush=True)
    for name in ("bounded", "textbook"):
        times = out[name]
        if len(times) >= 2:
            out[f"{name}_flat_ratio"] = round(times[max(times)] / times[min(times)], 2)
    print(json.dumps(out))
    return 0
