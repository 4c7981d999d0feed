"""A smooth random perturbation of a driver's commands, as DAgger's visits have.

The simulator's benchmark drives balls with it (the load that data collection
puts on the rig); an Ornstein-Uhlenbeck process keeps the perturbation smooth
over a correlation time, unlike the white noise of ``collect --noise``.
"""
from __future__ import annotations

import numpy as np

from actors.baseline import BaselineController
from common.rig import RigStep
from common.dynamics import PlateModel
from common.layout import Layout


class SmoothNoise:
    """Ornstein-Uhlenbeck noise on (n, 2) commands: correlation time ``tau`` (s), stationary std ``sigma`` (rad/s)."""

    def __init__(self, n: int, *, dt: float, rng: np.random.Generator, tau: float = 0.3, sigma: float = 0.3):
        self.value = np.zeros((n, 2))
        self.decay = np.exp(-dt / tau)
        self.kick = sigma * np.sqrt(1 - self.decay**2)
        self.rng = rng

    def sample(self) -> np.ndarray:
        """The next (n, 2) perturbation (one control period later)."""
        self.value = self.decay * self.value + self.kick * self.rng.standard_normal(self.value.shape)
        return self.value


class PerturbedBaseline:
    """The baseline path follower on the state estimate, plus :class:`SmoothNoise`, for ``n`` balls."""

    def __init__(self, layout: Layout, model: PlateModel, n: int, *, dt: float, rng: np.random.Generator):
        self.controller = BaselineController(layout, model)
        self.noise = SmoothNoise(n, dt=dt, rng=rng)

    def commands(self, obs: RigStep) -> np.ndarray:
        noise = self.noise.sample()
        return self.controller.act_batch(obs.estimate, obs.waypoint, obs.step) + noise


def points_on_path(layout: Layout, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 2) points drawn uniformly along uniformly drawn segments of the reference path."""
    wp = layout.waypoints
    seg = rng.integers(0, len(wp) - 1, n)
    t = rng.uniform(0, 1, (n, 1))
    return wp[seg] + t * (wp[seg + 1] - wp[seg])
