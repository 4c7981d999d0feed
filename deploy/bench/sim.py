"""``labyrinth bench sim``: speed of the simulated rig.

* ``single_realtime_factor``: simulated seconds per wall second for one ball
  (physics, sensing, filter and progress tracking; commands precomputed).
* ``vector_ball_steps_per_s``: ball-control-steps per wall second of the
  vectorised rig at 1, 64 and 1024 balls, counting running balls only.

The load is what data collection sees: balls driven along the reference path
by the baseline controller (vectorised) on the state estimate, with a smooth
random perturbation of the commands (an Ornstein-Uhlenbeck process) as
DAgger's visits have. The vectorised runs start the balls spread along the
path. Only the rig's step is timed, not the controller.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from actors.baseline import BaselineController
from actors.rig import SimRig
from deploy import options


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="speed of the simulated rig", description=__doc__)
    options.add_layout(p)
    p.add_argument("--seconds", type=float, default=2.0, help="wall seconds to spend per measurement (default: 2)")
    p.add_argument("--seed", type=int, default=0)
    options.add_rig(p)
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    layout = options.load_layout(args)
    cfg = options.rig_config(args)
    rng = np.random.default_rng(args.seed)
    result = {"layout": layout.name, "control_hz": cfg.control_hz, "substeps": cfg.substeps}
    result["single_realtime_factor"] = round(_single(layout, cfg, rng, args.seconds), 1)
    result["vector_ball_steps_per_s"] = {
        str(n): round(_vector(layout, cfg, n, rng, args.seconds)) for n in (1, 64, 1024)
    }
    print(json.dumps(result))
    return 0


class _Load:
    """Baseline commands plus a smooth random perturbation."""

    def __init__(self, layout, cfg, n: int, rng: np.random.Generator):
        self.controller = BaselineController(layout, cfg.model)
        self.noise = np.zeros((n, 2))
        self.decay = np.exp(-cfg.dt / 0.3)
        self.kick = 0.3 * np.sqrt(1 - self.decay**2)
        self.rng = rng

    def commands(self, obs) -> np.ndarray:
        self.noise = self.decay * self.noise + self.kick * self.rng.standard_normal(self.noise.shape)
        return self.controller.act_batch(obs.estimate, obs.waypoint, obs.step) + self.noise


def _on_path(layout, n: int, rng: np.random.Generator) -> np.ndarray:
    wp = layout.waypoints
    seg = rng.integers(0, len(wp) - 1, n)
    t = rng.uniform(0, 1, (n, 1))
    return wp[seg] + t * (wp[seg + 1] - wp[seg])


def _single(layout, cfg, rng, seconds: float) -> float:
    rig = SimRig(layout, cfg, n=1)
    load = _Load(layout, cfg, 1, rng)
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
    load = _Load(layout, cfg, n, rng)
    ball_steps, timed = 0, 0.0
    while timed < seconds:
        positions = _on_path(layout, n, rng)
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
