"""Vectorised physics of many independent balls on one board (numpy).

Each control step holds the tilt-rate commands and integrates the shared ball
model (:mod:`common.dynamics`) over ``substeps`` physics steps with
semi-implicit Euler, the actuators as first-order lags with rate and angle
limits, the surface slope as a disturbance, and contacts from
:mod:`actors.collision`. Balls far from every wall and hole (per the broad
phase, over the whole control step) skip contact work.
"""
from __future__ import annotations

import math

import numpy as np

from actors.collision import CollisionGrid, in_hole, resolve_contacts
from actors.rig_config import RigConfig
from actors.surface import HeightField
from common import dynamics
from common.layout import Layout


class BallPhysics:
    """True state of ``n`` balls: position, velocity, tilt, actuator rate, alive."""

    def __init__(self, layout: Layout, config: RigConfig, n: int = 1):
        self.layout = layout
        self.config = config
        self.model = config.model
        self.grid = CollisionGrid(layout)
        self.surface = HeightField(math.radians(config.surface_deg), config.surface_wavelength_m, config.surface_seed)
        self.tilt_max = self.model.tilt_max
        self.tau = np.array([config.lag_alpha_s, config.lag_beta_s])
        # Bound on how far a ball can travel in one control step beyond |v| T.
        slope_max = float(np.abs(self.surface._grad_weights).sum(axis=0).max()) if not self.surface.flat else 0.0
        self.accel_max = self.model.gain * (math.sin(float(self.tilt_max.max())) + slope_max) + 0.5
        self.resize(n)

    def resize(self, n: int) -> None:
        self.n = n
        self.pos = np.zeros((n, 2))
        self.vel = np.zeros((n, 2))
        self.tilt = np.zeros((n, 2))
        self.rate = np.zeros((n, 2))
        self.alive = np.ones(n, dtype=bool)
        self.contacts = 0

    @property
    def state(self) -> np.ndarray:
        """(n, 6) true state (x, y, vx, vy, alpha, beta)."""
        return np.concatenate([self.pos, self.vel, self.tilt], axis=1)

    def place(self, index: np.ndarray | slice, pos: np.ndarray, vel: np.ndarray | None = None, tilt: np.ndarray | None = None) -> None:
        """Put balls at rest (or with ``vel``/``tilt``) and mark them alive."""
        self.pos[index] = pos
        self.vel[index] = 0.0 if vel is None else vel
        self.tilt[index] = 0.0 if tilt is None else tilt
        self.rate[index] = 0.0
        self.alive[index] = True

    def step(self, commands: np.ndarray) -> np.ndarray:
        """Advance one control period under (n, 2) tilt-rate commands.

        Returns the mask of balls that fell into a hole during this step.
        """
        cfg = self.config
        rmax = self.model.rate_max
        u = np.minimum(np.maximum(np.nan_to_num(commands, nan=0.0), -rmax), rmax)
        T = cfg.dt
        substeps = cfg.substeps
        # Keep the distance per physics step well under the wall half-thickness plus
        # ball radius, whatever the speed: no tunnelling.
        reach = self.layout.ball_radius + self.layout.wall_half_thickness
        vmax = float(np.sqrt((self.vel**2).sum(axis=1)).max(initial=0.0)) + self.accel_max * T
        substeps = max(substeps, int(math.ceil(vmax * T / (0.4 * reach))))
        h = T / substeps
        lag = 1.0 - np.exp(-h / np.maximum(self.tau, 1e-9))

        alive = np.flatnonzero(self.alive)
        fell = np.zeros(self.n, dtype=bool)
        if len(alive) == 0:
            return fell
        full = len(alive) == self.n
        pos = self.pos if full else self.pos[alive]
        vel = self.vel if full else self.vel[alive]
        tilt = self.tilt if full else self.tilt[alive]
        rate = self.rate if full else self.rate[alive]
        u = u if full else u[alive]

        travel = np.sqrt((vel**2).sum(axis=1)) * T + 0.5 * self.accel_max * T * T
        i, j = self.grid.cells(pos)
        near_wall = self.grid.wall_clearance[i, j] < travel + 1e-3
        near_hole = self.grid.hole_clearance[i, j] < travel + 1e-3
        tilts, rate[:] = self._actuators(u, rate, tilt, lag, h, substeps)
        # The surface slope is sampled once per control step, at the midpoint of
        # the step's predicted path (second-order accurate in the step).
        slope = 0.0 if self.surface.flat else self.surface.slope(pos + vel * (0.5 * T))
        near = near_wall | near_hole
        lost = np.zeros(len(pos), dtype=bool)
        if near.all():
            self._integrate_contacts(pos, vel, tilts, slope, h, near_wall, near_hole, lost)
        elif not near.any():
            self._integrate_free(pos, vel, tilts, slope, h)
        else:
            idx = np.flatnonzero(near)
            free = np.flatnonzero(~near)
            p, v = pos[free], vel[free]
            self._integrate_free(p, v, tilts[:, free], slope if np.isscalar(slope) else slope[free], h)
            pos[free], vel[free] = p, v
            p, v, l = pos[idx], vel[idx], lost[idx]
            self._integrate_contacts(p, v, tilts[:, idx], slope if np.isscalar(slope) else slope[idx], h, near_wall[idx], near_hole[idx], l)
            pos[idx], vel[idx], lost[idx] = p, v, l
        tilt[:] = tilts[-1]
        if lost.any():
            # A lost ball stays where it fell, at rest.
            vel[lost] = 0.0
            rate[lost] = 0.0
        if not full:
            self.pos[alive], self.vel[alive], self.tilt[alive], self.rate[alive] = pos, vel, tilt, rate
        fell[alive[lost]] = True
        self.alive &= ~fell
        return fell

    def _integrate_free(self, pos, vel, tilts, slope, h) -> None:
        """Balls that cannot touch a wall or hole this step, all sub-steps at once.

        Gravity along the tilt is taken at every sub-step; the velocity-dependent
        drag (damping, rolling resistance) is frozen at the step's start
        velocity, a relative error of order damping x period (< 1 %).
        """
        acc = dynamics.ball_acceleration(vel, tilts, self.model, slope=slope)  # (s, n, 2)
        vels = vel + np.cumsum(acc, axis=0) * h
        pos += vels.sum(axis=0) * h
        vel[:] = vels[-1]

    def _integrate_contacts(self, pos, vel, tilts, slope, h, near_wall, near_hole, lost) -> None:
        """Balls near a wall or hole, sub-step by sub-step with contacts and hole checks."""
        walls = np.flatnonzero(near_wall)
        holes = np.flatnonzero(near_hole)
        for k in range(len(tilts)):
            vel += dynamics.ball_acceleration(vel, tilts[k], self.model, slope=slope) * h
            pos += vel * h
            if len(walls):
                p, v = pos[walls], vel[walls]
                if resolve_contacts(self.grid, p, v, self.config.restitution):
                    pos[walls], vel[walls] = p, v
                    self.contacts += 1
            if len(holes):
                lost[holes] |= in_hole(self.layout, pos[holes])

    def _actuators(self, u, rate, tilt, lag, h, substeps) -> tuple[np.ndarray, np.ndarray]:
        """Tilt at each sub-step under a held command: first-order lag, angle limits.

        The lag has a closed form over the held command, so all sub-steps come
        from one vectorised expression; only a step that reaches an angle limit
        is integrated sub-step by sub-step (the actuator stops at its limit).
        """
        decay = (1.0 - lag) ** np.arange(1, substeps + 1)[:, None, None]  # (s, 1, 2)
        rates = u + (rate - u) * decay  # (s, n, 2)
        tilts = tilt + np.cumsum(rates, axis=0) * h
        lim = self.tilt_max
        if np.any(np.abs(tilts) > lim):
            tilts = np.empty_like(rates)
            current = tilt.copy()
            for k in range(substeps):
                current = np.minimum(np.maximum(current + rates[k] * h, -lim), lim)
                tilts[k] = current
        return tilts, rates[-1]
