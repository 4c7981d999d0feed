"""Issue 18's label checks on the dataset of an online run, printed as three JSON lines.

1. The solvers' shares (the fallback's) and the commonest statuses.
2. The labels at the rate bound (|u| = rate_max on either axis).
3. The warm start's influence: the first episodes' visited states labelled again in order, warm as the
   labeller did (which must give back the stored labels) and cold (no warm start; the plans the
   tracker follows solved from scratch); the largest per-axis difference of each pair::

    python tools/label_check.py RUN/data --layout brio --episodes 4
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from actors.sim import presets  # noqa: E402
from common import dataset, layout as layouts  # noqa: E402
from common.roles import StepContext  # noqa: E402
from common.solvers import LMPC, NMPC, NONE  # noqa: E402
from labeler.config import ExpertConfig  # noqa: E402
from labeler.expert import Expert  # noqa: E402


def spread(d: np.ndarray) -> dict:
    return {"median": float(np.median(d)), "p90": float(np.percentile(d, 90)), "p99": float(np.percentile(d, 99)),
            "max": float(d.max())}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("data", help="the run's dataset directory (RUN/data)")
    p.add_argument("--layout", default="brio")
    p.add_argument("--preset", default="real", choices=("nominal", "real"))
    p.add_argument("--episodes", type=int, default=4, help="episodes to label again (their first 120 states)")
    a = p.parse_args(argv)
    s = dataset.read(dataset.shard_paths([a.data]))
    solver = s.solver_names()
    codes, counts = np.unique(s.status, return_counts=True)
    print(json.dumps({"rows": len(s), **{k: float((solver == k).mean()) for k in (NMPC, LMPC, NONE)},
                      "statuses": {s.statuses[k]: int(v) for k, v in zip(codes, counts) if v >= 0.001 * len(s)}}))
    lay, cfg = layouts.load(a.layout), presets.preset(a.preset)
    u = s.commands[s.trainable]
    at = np.abs(u) >= cfg.model.rate_max - 1e-6
    print(json.dumps({"at_rate_bound_either_axis": float(at.any(axis=1).mean()), "per_axis": at.mean(axis=0).round(4).tolist(),
                      "abs_command_median": np.median(np.abs(u), axis=0).round(3).tolist()}))
    warm = Expert(lay, cfg.model, ExpertConfig(), dt=cfg.dt)
    cold = Expert(lay, cfg.model, replace(ExpertConfig(), warm_max_gap=0), dt=cfg.dt)  # never warm-started
    episodes = [e for e in np.unique(s.episode) if (s.episode == e).sum() > 40][: a.episodes]
    to_stored, to_cold = [], []
    for episode in episodes:
        rows = np.flatnonzero(s.episode == episode)
        rows = rows[np.argsort(s.step[rows])][:120]
        warm.forget()
        cold.forget()
        for i in rows:
            context = StepContext(int(s.step[i]), int(s.waypoint[i]), int(episode))
            lw, lc = warm.label(s.states[i], context), cold.label(s.states[i], context)
            if lw.ok and lc.ok and np.all(np.isfinite(s.commands[i])):
                to_stored.append(np.abs(lw.commands - s.commands[i]).max())
                to_cold.append(np.abs(lw.commands - lc.commands).max())
    print(json.dumps({"states": len(to_stored), "episodes": len(episodes), "warm_vs_stored": spread(np.array(to_stored)),
                      "warm_vs_cold": spread(np.array(to_cold))}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
