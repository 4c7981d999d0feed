"""The expert's label applied as the command of every step: does the labeller itself drive?

A network that imitates its labels well drives about as its labeller would if
that label were executed at every control step. This drives the simulated rig
with ``Expert.label`` of exactly each visited estimate, one label a step, and
prints each episode's end and last waypoint::

    python tools/label_controller.py --layout brio --label plan --seed 27000 --episodes 15
    python tools/label_controller.py --layout brio --label tracked --seed 27000 --episodes 15
    python tools/label_controller.py --layout brio --label ahead --ahead 2 --seed 27000 --episodes 15

``plan``: the first command of the plan from the state itself (plan delay 0);
``tracked``: the online label, the tracker along the plan made 2 steps earlier
in the episode (``ExpertConfig()``); ``ahead``: the first command of the plan
from the state the model predicts ``--ahead`` periods later (the offline
expert's label, ``labeler.config.offline``).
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
from actors.sim.rig import SimRig  # noqa: E402
from common import layout as layouts  # noqa: E402
from common.roles import StepContext  # noqa: E402
from labeler.config import ExpertConfig  # noqa: E402
from labeler.expert import Expert  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--layout", default="brio")
    p.add_argument("--preset", default="real", choices=("nominal", "real"))
    p.add_argument("--label", required=True, choices=("plan", "tracked", "ahead"))
    p.add_argument("--ahead", type=int, default=2, help="with --label ahead: periods ahead (default 2)")
    p.add_argument("--seed", type=int, default=27000)
    p.add_argument("--episodes", type=int, default=15)
    a = p.parse_args(argv)
    lay, cfg = layouts.load(a.layout), presets.preset(a.preset)
    config = {"plan": replace(ExpertConfig(), plan_delay_steps=0), "tracked": ExpertConfig(),
              "ahead": replace(ExpertConfig(), plan_delay_steps=0, plan_ahead_steps=a.ahead)}[a.label]
    expert = Expert(lay, cfg.model, config, dt=cfg.dt)
    runs = []
    for seed in range(a.seed, a.seed + a.episodes):
        rig = SimRig(lay, cfg)
        obs = rig.reset(seed)
        expert.forget()
        u = np.zeros(2)
        while obs.running[0]:
            label = expert.label(obs.estimate[0].copy(), StepContext(obs.step, int(obs.waypoint[0]), seed))
            u = label.commands if label.ok else u  # a state no solver labels: the last command holds
            obs = rig.step(u)
        runs.append({"seed": seed, "status": str(obs.status[0]), "last_waypoint": int(obs.waypoint[0])})
        print(json.dumps(runs[-1]), flush=True)
    goals = sum(r["status"] == "goal" for r in runs)
    past10 = sum(r["status"] == "goal" or r["last_waypoint"] > 10 for r in runs)
    print(json.dumps({"label": a.label, "layout": a.layout, "episodes": len(runs), "goal": goals, "past_waypoint_10": past10}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
