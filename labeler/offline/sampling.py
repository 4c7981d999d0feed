"""States near the reference path the way online DAgger visits them, for labelling benchmarks.

A rollout starts from a perturbed state near the path (position, velocity and
tilt off the nominal) and moves on under a command plus the error of an
imperfect learner, integrated with the shared model; each state is seen
through estimation noise::

    sampler = PerturbedStates(layout, model, Perturbation(), rng, dt=rig.dt)
    state, waypoint = sampler.start()
    seen = sampler.observe(state)                 # what the labeller is given
    state = sampler.advance(state, command)       # the next true state
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common import dynamics
from common.dynamics import PlateModel
from common.geometry import BoardGeometry
from common.layout import Layout


@dataclass(frozen=True)
class Perturbation:
    """How far sampled states lie from the nominal path, and the noise on them."""

    position_m: float = 0.003
    """Standard deviation of the position offset from the path (m)."""
    speed_max: float = 0.1
    """Nominal speeds along the path are uniform in [0, speed_max] (m/s)."""
    velocity: float = 0.03
    """Standard deviation of the velocity offset (m/s)."""
    tilt_deg: float = 2.0
    """Standard deviation of the tilt (degrees)."""
    command: float = 0.3
    """Standard deviation of the learner's command error in rollouts (rad/s)."""
    estimate_position_m: float = 0.0007
    """Estimation noise on position (m)."""
    estimate_velocity: float = 0.01
    """Estimation noise on velocity (m/s)."""
    estimate_tilt_deg: float = 0.25
    """Estimation noise on tilt (degrees)."""


class PerturbedStates:
    """Perturbed states near the path and their rollouts under the true model."""

    def __init__(self, layout: Layout, model: PlateModel, perturb: Perturbation, rng: np.random.Generator, *, dt: float):
        self.layout, self.model, self.p, self.rng = layout, model, perturb, rng
        self.geometry = BoardGeometry(layout)
        self.dt = dt

    def start(self) -> tuple[np.ndarray, int]:
        """A perturbed state at a uniformly drawn place on the path, and the waypoint its segment starts at."""
        g, p, rng = self.geometry, self.p, self.rng
        while True:
            i = int(rng.integers(0, len(g.path)))
            tangent = g.direction[i] / max(g.segment_length[i], 1e-12)
            pos = g.path[i, :2] + rng.uniform() * g.direction[i] + rng.normal(0.0, p.position_m, 2)
            if not self.on_board(np.concatenate([pos, np.zeros(4)])):
                continue
            vel = tangent * rng.uniform(0.0, p.speed_max) + rng.normal(0.0, p.velocity, 2)
            tilt = np.clip(rng.normal(0.0, np.radians(p.tilt_deg), 2), -self.model.tilt_max, self.model.tilt_max)
            return np.concatenate([pos, vel, tilt]), i

    def on_board(self, state: np.ndarray) -> bool:
        """Inside the border, out of every hole and wall (a ball that could be there)."""
        lay, pos = self.layout, state[:2]
        if np.any(np.abs(pos) > lay.centre_limit):
            return False
        if len(lay.holes) and np.min(np.linalg.norm(lay.holes - pos, axis=1)) < lay.hole_radius:
            return False
        return float(self.geometry.wall_clearance(pos)[0]) >= lay.ball_radius

    def observe(self, state: np.ndarray) -> np.ndarray:
        """``state`` seen through estimation noise (positions clipped to the board)."""
        p, rng = self.p, self.rng
        noise = np.concatenate([
            rng.normal(0.0, p.estimate_position_m, 2),
            rng.normal(0.0, p.estimate_velocity, 2),
            rng.normal(0.0, np.radians(p.estimate_tilt_deg), 2),
        ])
        seen = state + noise
        seen[:2] = np.clip(seen[:2], -self.layout.half_extent, self.layout.half_extent)
        return seen

    def advance(self, state: np.ndarray, command: np.ndarray) -> np.ndarray:
        """The true state one period later under ``command`` plus the learner's error."""
        m = self.model
        u = np.clip(command + self.rng.normal(0.0, self.p.command, 2), -m.rate_max, m.rate_max)
        nxt = dynamics.rk4(lambda s, v: dynamics.derivative(s, v, m), state, u, self.dt)
        nxt[4:6] = np.clip(nxt[4:6], -m.tilt_max, m.tilt_max)
        return nxt
