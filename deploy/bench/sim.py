"""``labyrinth bench sim``: speed of the simulated rig.

* ``single_realtime_factor``: simulated seconds per wall second for one ball
  (physics, sensing, filter and progress tracking; the controller is not timed).
* ``vector_ball_steps_per_s``: ball-control-steps per wall second of the
  vectorised rig at 1, 64 and 1024 balls, counting running balls only.

The load is what data collection sees: balls driven along the reference path
by the baseline controller (vectorised) on the state estimate, with a smooth
random perturbation of the commands (``actors.perturb.PerturbedBaseline``) as
DAgger's visits have. The vectorised runs start the balls spread along the
path. Only the rig's step is timed, not the controller.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from actors.perturb import PerturbedBaseline, points_on_path
from actors.sim.rig import SimRig
from common import layout as layouts
from deploy.options import RigOptions, add_layout, non_negative_int, positive_float


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="speed of the simulated rig", description=__doc__)
    add_layout(p)
    p.add_argument("--seconds", type=positive_float, default=2.0, help="wall seconds to spend per measurement (default: 2)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="seed of the starts and the perturbation (default: 0)")
    RigOptions.add(p)
    p.set_defaults(handler=lambda args: main(args.layout, RigOptions.from_args(args), args.seconds, args.seed))


def main(layout_name: str, rig: RigOptions, seconds: float, seed: int) -> int:
    layout = layouts.load(layout_name)
    cfg = rig.config()
    rng = np.random.default_rng(seed)
    result = {"layout": layout.name, "control_hz": cfg.control_hz, "substeps": cfg.substeps}
    result["single_realtime_factor"] = round(_single(layout, cfg, rng, seconds), 1)
    result["vector_ball_steps_per_s"] = {
        str(n): round(_vector(layout, cfg, n, rng, seconds)) for n in (1, 64, 1024)
    }
    print(json.dumps(result))
    return 0


def _single(layout, cfg, rng, seconds: float) -> float:
    rig = SimRig(layout, cfg, n=1)
    load = PerturbedBaseline(layout, cfg.model, 1, dt=cfg.dt, rng=rng)
    obs = rig.reset(int(rng.integers(1 << 30)))
    simulated, timed = 0, 0.0
    while timed < seconds:
        u = load.commands(obs)
        t0 = time.perf_counter()
        obs = rig.step(u)
        timed += time.perf_counter() - t0
        simulated += 1
        if not obs.running[0]:
            obs = rig.reset(int(rng.integers(1 << 30)))
    return simulated * cfg.dt / timed


def _vector(layout, cfg, n: int, rng, seconds: float) -> float:
    rig = SimRig(layout, cfg, n=n)
    load = PerturbedBaseline(layout, cfg.model, n, dt=cfg.dt, rng=rng)
    ball_steps, timed = 0, 0.0
    while timed < seconds:
        positions = points_on_path(layout, n, rng)
        obs = rig.reset(int(rng.integers(1 << 30)), positions=positions)
        rig.start_progress_at(positions)
        for _ in range(50):
            u = load.commands(obs)
            running = int(obs.running.sum())
            t0 = time.perf_counter()
            obs = rig.step(u)
            timed += time.perf_counter() - t0
            ball_steps += running
    return ball_steps / timed
