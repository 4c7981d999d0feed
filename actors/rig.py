"""The simulated rig: physics, camera and tilt sensing, state estimate, episodes.

``SimRig`` runs ``n`` balls at once (``n = 1`` for an ordinary episode). Each
control step applies the commands, advances the physics, measures with noise
and latency, filters, and tracks progress on the estimate (what a controller
may use) and on the true state (what the evaluation scores).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from actors.collision import resolve_contacts
from actors.kalman import KalmanFilter
from actors.physics import BallPhysics
from actors.rig_config import RigConfig
from common.geometry import BoardGeometry, PathTracker, Progress
from common.layout import Layout

logger = logging.getLogger(__name__)

RUNNING, GOAL, FELL, TIMEOUT = "running", "goal", "fell", "timeout"
STATUS_NAMES = np.array([RUNNING, GOAL, FELL, TIMEOUT])
_RUN, _GOAL, _FELL, _TIMEOUT = range(4)


@dataclass(frozen=True)
class RigStep:
    """What the rig reports after a control step, for ``n`` balls."""

    estimate: np.ndarray
    """(n, 6) filtered state (x, y, vx, vy, alpha, beta)."""
    waypoint: np.ndarray
    """(n,) last waypoint reached, tracked on the estimate."""
    codes: np.ndarray
    """(n,) status codes, indices into STATUS_NAMES."""
    step: int

    @property
    def status(self) -> np.ndarray:
        """(n,) one of running, goal, fell, timeout."""
        return STATUS_NAMES[self.codes]

    @property
    def running(self) -> np.ndarray:
        return self.codes == _RUN


class SimRig:
    """``n`` simulated balls on one board, measured and filtered like the real rig."""

    def __init__(self, layout: Layout, config: RigConfig | None = None, n: int = 1):
        self.layout = layout
        self.config = config or RigConfig()
        self.geometry = BoardGeometry(layout)
        self.physics = BallPhysics(layout, self.config, n)
        c = self.config
        self.kalman = KalmanFilter(c.model, c.dt, c.position_noise_m, np.radians(c.tilt_noise_deg), c.latency_frames)
        self.n = n
        self.bad_commands = 0
        """Non-finite commands received (replaced by zero)."""
        self.rng = np.random.default_rng(0)
        self.steps = 0

    def reset(self, seed: int, positions: np.ndarray | None = None) -> RigStep:
        """Start every ball near the first waypoint (or at ``positions``), at rest."""
        c = self.config
        self.rng = np.random.default_rng(seed)
        if positions is None:
            positions = self.layout.start + self.rng.normal(0.0, c.start_noise_m, (self.n, 2))
        positions = np.asarray(positions, dtype=float).reshape(self.n, 2)
        limit = self.layout.centre_limit
        bad = ~np.all(np.isfinite(positions) & (np.abs(positions) <= limit), axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"rig: start position {positions[i].tolist()} of ball {i} is not on the board; "
                f"a ball centre needs |x| <= {limit[0]:.4f} and |y| <= {limit[1]:.4f} (metres from the centre)"
            )
        self.physics.place(slice(None), positions)
        self.steps = 0
        self.codes = np.full(self.n, _RUN)
        # One tracker for both: rows [0, n) follow the true state (what the
        # evaluation scores; it never tunnels), rows [n, 2n) the estimate (what
        # a controller may use).
        self.tracker = PathTracker(self.geometry, 2 * self.n, check_jumps=np.repeat([False, True], self.n))
        self.tracker.reset(np.concatenate([positions, positions]))
        self._last_pos = self.physics.pos.copy()
        pos_meas, tilt_meas = self._measure()
        self.kalman.reset(pos_meas, tilt_meas)
        return RigStep(self.kalman.estimate, self.waypoint, self.codes.copy(), 0)

    def _measure(self) -> tuple[np.ndarray, np.ndarray]:
        c = self.config
        seen = self._last_pos if c.latency_frames else self.physics.pos
        pos = seen + self.rng.normal(0.0, c.position_noise_m, seen.shape)
        tilt = self.physics.tilt + self.rng.normal(0.0, np.radians(c.tilt_noise_deg), (self.n, 2))
        return pos, tilt

    def step(self, commands: np.ndarray) -> RigStep:
        """Apply (n, 2) commands (or (2,) for one ball) for one control period.

        A non-finite command (a controller's NaN) is replaced by zero, which
        holds the board's tilt, and counted in ``bad_commands`` with a warning:
        the episode and what it collected go on.
        """
        commands = np.asarray(commands, dtype=float)
        if commands.size != 2 * self.n:
            raise ValueError(f"rig: expected {self.n} x 2 commands, got shape {commands.shape}")
        commands = commands.reshape(self.n, 2)
        bad = ~np.isfinite(commands)
        if bad.any():
            rows = int(bad.any(axis=1).sum())
            self.bad_commands += rows
            logger.warning("rig: %d non-finite command(s) replaced by 0 (hold tilt); %d so far", rows, self.bad_commands)
            commands = np.where(bad, 0.0, commands)
        running = self.codes == _RUN
        if not running.all():
            commands = np.where(running[:, None], commands, 0.0)
        self._last_pos = self.physics.pos.copy()
        fell = self.physics.step(commands)
        self.steps += 1
        pos_meas, tilt_meas = self._measure()
        estimate = self._keep_out_of_walls(self.kalman.update(pos_meas, tilt_meas, commands))
        self.tracker.update(np.concatenate([self.physics.pos, estimate[:, :2]]))
        c = self.config
        goal = np.linalg.norm(self.physics.pos - self.layout.goal, axis=1) < c.goal_tolerance_m
        new = np.where(fell, _FELL, np.where(goal, _GOAL, _RUN if self.steps < c.max_steps else _TIMEOUT))
        ended = running & (new != _RUN)
        if ended.any():
            self.codes[ended] = new[ended]
            self.physics.alive[ended] = False
        return RigStep(estimate, self.waypoint, self.codes.copy(), self.steps)

    def _keep_out_of_walls(self, estimate: np.ndarray) -> np.ndarray:
        """The filter's model has no walls: a ball pressed against one by the tilt
        would be estimated inside it, with a velocity it does not have. An
        estimate inside a wall or the border is pushed out and its velocity
        into the wall removed (a restitution of 0), in the filter's state too."""
        physics = self.physics
        if physics.alive.all() and not physics.near_wall.any():
            return estimate  # every ball is clear of the walls; so are estimates a few mm off
        grid = physics.grid
        i, j = grid.cells(estimate[:, :2])
        near = np.flatnonzero(grid.wall_clearance[i, j] < 0.0)
        if len(near) == 0:
            return estimate
        pos, vel = estimate[near, 0:2].copy(), estimate[near, 2:4].copy()
        cand = grid.candidates[i[near], j[near]]
        limit = self.layout.centre_limit
        if not resolve_contacts(pos, vel, grid.wall_lo[cand], grid.wall_hi[cand], self.layout.ball_radius, limit, 0.0):
            return estimate
        self.kalman.correct(near, pos, vel)
        return self.kalman.estimate

    @property
    def status(self) -> np.ndarray:
        """(n,) status names of the current episodes."""
        return STATUS_NAMES[self.codes]

    @property
    def waypoint(self) -> np.ndarray:
        """(n,) last waypoint reached, tracked on the estimate."""
        return self.tracker.last_waypoint[self.n :]

    def true_progress(self, i: int = 0) -> Progress:
        """Progress of ball ``i`` on its true state (what the evaluation scores)."""
        return self.tracker.progress(i)

    def start_progress_at(self, positions: np.ndarray) -> None:
        """Start progress from the balls' projections on the path (balls placed mid-course)."""
        self.tracker.place(np.concatenate([positions, positions]))

    @property
    def true_state(self) -> np.ndarray:
        return self.physics.state
