"""The simulated rig: physics, camera and tilt sensing, state estimate, episodes.

``SimRig`` runs ``n`` balls at once (``n = 1`` for an ordinary episode). Each
control step applies the commands, advances the physics, measures with noise
and latency, filters, and tracks progress on the estimate (what a controller
may use) and on the true state (what the evaluation scores).

Each reset draws the episode's true rig parameters (:mod:`actors.sim.mismatch`)
from their own seeded stream; the filter and every controller keep the
nominal ones. Sensing (:meth:`SimRig._measure`): the camera sees the position
one frame late (``latency_frames``) give or take its jitter, now and then
loses a frame, and the tilt sensor reads the actuator angle
``tilt_latency_s`` late. Jitter and lost frames come from a third stream, so
the measurement noise of a seed is the same whatever they are set to.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from actors.sim.collision import resolve_contacts
from actors.sim.kalman import KalmanFilter
from actors.sim.mismatch import Truth, draw_truth, truth_rng
from actors.sim.physics import BallPhysics
from actors.sim.config import RigConfig
from common.geometry import BoardGeometry, PathTracker, Progress
from common.layout import Layout
from common.rig import FELL_CODE, GOAL_CODE, RUN_CODE, STATUS_NAMES, TIMEOUT_CODE, RigStep

logger = logging.getLogger(__name__)

SENSING_STREAM = 0x5E45
"""Tag mixed with the episode seed for the camera's jitter and lost frames."""

class SimRig:
    """``n`` simulated balls on one board, measured and filtered like the real rig."""

    paced = False
    """Steps return at once (simulated time): a real-time loop holds the rate itself."""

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
        self.sensing_rng = np.random.default_rng([0, SENSING_STREAM])
        self.steps = 0
        self.frames_lost = 0
        """Camera frames lost since the last reset."""

    def reset(self, seed: int, positions: np.ndarray | None = None) -> RigStep:
        """Start every ball near the first waypoint (or at ``positions``), at rest.

        A drawn start is kept on the board: ``cyberrunner_easy`` starts 3 mm from its wall, 1.5 times the start
        noise, so about one seed in fourteen drew a start off the board and ended the episode (or the run)."""
        c = self.config
        self.rng = np.random.default_rng(seed)
        if positions is None:
            limit = self.layout.centre_limit
            drawn = self.layout.start + self.rng.normal(0.0, c.start_noise_m, (self.n, 2))
            positions = np.clip(drawn, -limit, limit)
        positions = np.asarray(positions, dtype=float).reshape(self.n, 2)
        self.sensing_rng = np.random.default_rng([seed, SENSING_STREAM])
        self.physics.set_truth(draw_truth(c, self.n, truth_rng(seed)))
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
        self.codes = np.full(self.n, RUN_CODE)
        # One tracker for both: rows [0, n) follow the true state (what the
        # evaluation scores; it never tunnels), rows [n, 2n) the estimate (what
        # a controller may use).
        self.tracker = PathTracker(self.geometry, 2 * self.n, check_jumps=np.repeat([False, True], self.n))
        self.tracker.reset(np.concatenate([positions, positions]))
        self._last_pos = self.physics.pos.copy()
        self._prev_pos = self._last_pos
        self.frames_lost = 0
        pos_meas, tilt_meas = self._measure()
        self.kalman.reset(pos_meas, tilt_meas)
        return RigStep(self.kalman.estimate, self.waypoint, self.codes.copy(), 0)

    @property
    def truth(self) -> Truth:
        """The true rig parameters of the current episode (never given to a controller)."""
        return self.physics.truth

    def _measure(self) -> tuple[np.ndarray, np.ndarray]:
        """Camera position and tilt sensor reading of every ball, with noise and latency."""
        c = self.config
        if c.camera_jitter_s > 0:
            seen = self._seen_position()
        else:
            seen = self._last_pos if c.latency_frames else self.physics.pos
        pos = seen + self.rng.normal(0.0, c.position_noise_m, seen.shape)
        physics = self.physics
        if c.tilt_latency_s > 0:  # the actuator's angle tilt_latency_s ago, within the last period
            angle = physics.tilt - (c.tilt_latency_s / c.dt) * (physics.tilt - physics.tilt_before)
        else:
            angle = physics.tilt
        tilt = angle + self.rng.normal(0.0, np.radians(c.tilt_noise_deg), (self.n, 2))
        return pos, tilt

    def _seen_position(self) -> np.ndarray:
        """Where the camera sees each ball: ``latency_frames`` periods plus a jitter ago,
        interpolated between the positions of the last three control instants."""
        c = self.config
        jitter = self.sensing_rng.normal(0.0, c.camera_jitter_s / c.dt, (self.n, 1))
        frames = np.maximum(c.latency_frames + np.minimum(np.maximum(jitter, -0.5), 0.5), 0.0)  # periods ago, <= 1.5
        # Piecewise-linear in the delay through the positions now, one and two periods ago.
        last = self._last_pos
        return last + np.maximum(1.0 - frames, 0.0) * (self.physics.pos - last) + np.maximum(frames - 1.0, 0.0) * (self._prev_pos - last)

    @property
    def dt(self) -> float:
        """The control period (s)."""
        return self.config.dt

    @property
    def rate_max(self) -> float:
        """The largest tilt-rate command (rad/s)."""
        return self.config.model.rate_max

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
        c = self.config
        bad = ~np.isfinite(commands)
        if bad.any():
            rows = int(bad.any(axis=1).sum())
            self.bad_commands += rows
            logger.warning("rig: %d non-finite command(s) replaced by 0 (hold tilt); %d so far", rows, self.bad_commands)
            commands = np.where(bad, 0.0, commands)
        running = self.codes == RUN_CODE
        if not running.all():
            commands = np.where(running[:, None], commands, 0.0)
        self._prev_pos = self._last_pos
        self._last_pos = self.physics.pos.copy()
        fell = self.physics.step(commands)
        self.steps += 1
        pos_meas, tilt_meas = self._measure()
        camera = c.frame_drop_prob == 0 or self.sensing_rng.random() >= c.frame_drop_prob
        if not camera:
            self.frames_lost += 1
        estimate = self._keep_out_of_walls(self.kalman.update(pos_meas, tilt_meas, commands, camera=camera))
        self.tracker.update(np.concatenate([self.physics.pos, estimate[:, :2]]))
        goal = np.linalg.norm(self.physics.pos - self.layout.goal, axis=1) < c.goal_tolerance_m
        new = np.where(fell, FELL_CODE, np.where(goal, GOAL_CODE, RUN_CODE if self.steps < c.max_steps else TIMEOUT_CODE))
        ended = running & (new != RUN_CODE)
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
