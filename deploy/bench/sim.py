"""``labyrinth bench sim``: speed of the simulated rig.

* ``single_realtime_factor``: simulated seconds per wall second for one ball
  (physics, sensing, filter and progress tracking; commands precomputed).
* ``vector_ball_steps_per_s``: ball-control-steps per wall second of the
  vectorised rig at 1, 64 and 1024 balls, counting running balls only.

The load is what data collection sees: balls spread along the reference path,
driven by a smooth random tilt target (an Ornstein-Uhlenbeck process, about
3 degrees RMS) through a proportional tilt loop on the state estimate.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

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
    """Smooth random tilt targets followed by a P loop on the estimated tilt."""

    def __init__(self, n: int, dt: float, rng: np.random.Generator):
        self.target = np.zeros((n, 2))
        self.decay = np.exp(-dt / 0.5)
        self.kick = np.radians(3.0) * np.sqrt(1 - self.decay**2)
        self.rng = rng

    def commands(self, estimate: np.ndarray) -> np.ndarray:
        self.target = self.decay * self.target + self.kick * self.rng.standard_normal(self.target.shape)
        return 8.0 * (self.target - estimate[:, 4:6])


def _on_path(layout, n: int, rng: np.random.Generator) -> np.ndarray:
    wp = layout.waypoints
    seg = rng.integers(0, len(wp) - 1, n)
    t = rng.uniform(0, 1, (n, 1))
    return wp[seg] + t * (wp[seg + 1] - wp[seg])


def _single(layout, cfg, rng, seconds: float) -> float:
    rig = SimRig(layout, cfg, n=1)
    load = _Load(1, cfg.dt, rng)
    obs = rig.reset(int(rng.integers(1 << 30)))
    simulated = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(100):
            obs = rig.step(load.commands(obs.estimate))
            simulated += 1
            if not obs.running[0]:
                obs = rig.reset(int(rng.integers(1 << 30)))
    return simulated * cfg.dt / (time.perf_counter() - t0)


def _vector(layout, cfg, n: int, rng, seconds: float) -> float:
    rig = SimRig(layout, cfg, n=n)
    load = _Load(n, cfg.dt, rng)
    ball_steps = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        obs = rig.reset(int(rng.integers(1 << 30)), positions=_on_path(layout, n, rng))
        for _ in range(50):
            ball_steps += int(obs.running.sum())
            obs = rig.step(load.commands(obs.estimate))
    return ball_steps / (time.perf_counter() - t0)
