"""Vectorised physics of many independent balls on one board (numpy).

Each control step holds the tilt-rate commands and integrates the shared ball
model (:mod:`common.dynamics`) over ``substeps`` physics steps with
semi-implicit Euler: the actuators as first-order lags with rate and angle
limits, the servo backlash between actuator and board, the surface slope as a
disturbance, and contacts from :mod:`actors.sim.collision`.

The model, lags, tilt offset and backlash are the rig's *true* parameters
(:class:`actors.sim.mismatch.Truth`), which the rig draws per episode; until then
they are the config's nominal ones. ``tilt`` is the actuator's angle, what the
tilt sensor reads; the ball feels the board's angle, which lags it by the
backlash and leans by the calibration offset.

Speed comes from doing the common case in bulk. Every ball's motion over the
whole control step is first integrated in one vectorised pass as if nothing
were in its way; then every sub-step position is tested against the walls and
holes the ball could reach in this step (from the broad phase). Balls that
touch nothing keep the bulk result; the few that touch a wall, the border or
a hole are integrated again sub-step by sub-step with contacts resolved.
"""
from __future__ import annotations

import math

import numpy as np

from actors.sim.collision import CollisionGrid, in_hole, resolve_contacts
from actors.sim.mismatch import Truth, nominal_truth
from actors.sim.config import RigConfig
from actors.sim.surface import build_surface
from common import dynamics
from common.layout import Layout


class BallPhysics:
    """True state of ``n`` balls: position, velocity, tilt, actuator rate, alive."""

    def __init__(self, layout: Layout, config: RigConfig, n: int = 1):
        self.layout = layout
        self.config = config
        self.grid = CollisionGrid(layout)
        self.surface = build_surface(layout, config)
        self.tilt_max = config.model.tilt_max
        self.reach = layout.ball_radius
        """A ball touches a wall box when its centre is this close."""
        self.crossing = layout.ball_radius + layout.wall_half_thickness
        """Half of the shortest distance a centre must travel through a wall to tunnel."""
        self.resize(n)

    def set_truth(self, truth: Truth) -> None:
        """Use ``truth`` (for all ``n`` balls) as the rig's true parameters from now on."""
        self.truth = truth
        self.model = truth.model
        """The true ball model (per-ball arrays when drawn)."""
        self.tau = truth.lag_s
        self._decay: dict[int, np.ndarray] = {}
        # Bound on the ball's acceleration, for how far it can travel in a step.
        if truth.nominal:
            self.accel_max = self.model.gain * (math.sin(float(self.tilt_max.max())) + self.surface.max_slope) + 0.5
        else:
            lean = 0.0 if truth.tilt_offset is None else float(np.abs(truth.tilt_offset).max())
            self.accel_max = truth.max_gain() * (math.sin(float(self.tilt_max.max()) + lean) + self.surface.max_slope) + 0.5

    def resize(self, n: int) -> None:
        self.n = n
        self.pos = np.zeros((n, 2))
        self.vel = np.zeros((n, 2))
        self.tilt = np.zeros((n, 2))
        self.rate = np.zeros((n, 2))
        self.board = np.zeros((n, 2))
        """Angle of the board itself (rad): the actuator's ``tilt`` less the servo play not yet taken up."""
        self.tilt_before = np.zeros((n, 2))
        """Actuator angles at the start of the last step (for a tilt sensor with latency)."""
        self.alive = np.ones(n, dtype=bool)
        self.contacts = 0
        """Sub-steps, summed over balls, in which a contact was resolved."""
        self.near_wall = np.ones(n, dtype=bool)
        """Balls (alive at the last step) that were within a step's travel of a wall or the border."""
        if getattr(self, "truth", None) is None or not self.truth.nominal:
            self.set_truth(nominal_truth(self.config))

    @property
    def state(self) -> np.ndarray:
        """(n, 6) true state (x, y, vx, vy, alpha, beta)."""
        return np.concatenate([self.pos, self.vel, self.tilt], axis=1)

    def place(self, index, pos: np.ndarray, vel: np.ndarray | None = None, tilt: np.ndarray | None = None) -> None:
        """Put balls at ``pos`` at rest (or with ``vel``/``tilt``) and mark them alive."""
        self.pos[index] = pos
        self.vel[index] = 0.0 if vel is None else vel
        self.tilt[index] = 0.0 if tilt is None else tilt
        self.board[index] = self.tilt[index]
        self.tilt_before[index] = self.tilt[index]
        self.rate[index] = 0.0
        self.alive[index] = True

    def step(self, commands: np.ndarray) -> np.ndarray:
        """Advance one control period under (n, 2) finite tilt-rate commands.

        Returns the mask of balls that fell into a hole during this step.
        """
        fell = np.zeros(self.n, dtype=bool)
        full = bool(self.alive.all())
        alive = slice(None) if full else np.flatnonzero(self.alive)
        if not full and len(alive) == 0:
            return fell
        T = self.config.dt
        rmax = self.model.rate_max
        u = np.minimum(np.maximum(commands[alive], -rmax), rmax)  # finite: the rig replaces NaN
        # Views when every ball is alive (the common case), copies otherwise.
        pos, vel, tilt, rate = self.pos[alive], self.vel[alive], self.tilt[alive], self.rate[alive]
        truth = self.truth if full or self.truth.nominal else self.truth.subset(alive)
        self.tilt_before[:] = self.tilt

        # Keep the distance per sub-step well under wall half-thickness plus ball
        # radius, whatever the speed: no tunnelling.
        speed = np.sqrt((vel * vel).sum(axis=1))
        travel = speed * T + 0.5 * self.accel_max * T * T
        substeps = max(self.config.substeps, int(math.ceil(float(travel.max()) / (0.4 * self.crossing))))
        h = T / substeps
        tilts, rates = self._actuators(u, rate, tilt, h, substeps, alive)
        leans = self._board_angles(tilt, tilts, truth, alive)
        # The surface slope is sampled once per control step, at the midpoint of
        # the step's predicted path (second-order accurate in the step).
        slope = 0.0 if self.surface.flat else self.surface.slope(pos + vel * (0.5 * T))

        acc, vels, paths = self._free_paths(pos, vel, leans, slope, h, truth.model)
        first = self._first_event(pos, paths, travel)
        lost = np.zeros(len(pos), dtype=bool)
        blocked = first < substeps
        if not blocked.any():
            pos[:], vel[:] = paths[-1], vels[-1]
        else:
            b = np.flatnonzero(blocked)
            k0 = int(first[b].min())
            p = (pos[b] if k0 == 0 else paths[k0 - 1, b]).copy()
            v = (vel[b] if k0 == 0 else vels[k0 - 1, b]).copy()
            l = lost[b]
            free = ~blocked
            pos[free], vel[free] = paths[-1, free], vels[-1, free]
            self._integrate_contacts(p, v, acc[k0:, b], h, l, bool((travel[b] > self.grid.step_reach).any()))
            pos[b], vel[b], lost[b] = p, v, l
        tilt[:] = tilts[-1]
        rate[:] = rates
        if lost.any():  # a lost ball stays where it fell, at rest
            vel[lost] = 0.0
            rate[lost] = 0.0
            idx = np.arange(self.n)[alive][lost]
            fell[idx] = True
            self.alive[idx] = False
        if not full:
            self.pos[alive], self.vel[alive], self.tilt[alive], self.rate[alive] = pos, vel, tilt, rate
        return fell

    def _board_angles(self, start, tilts, truth: Truth, alive) -> np.ndarray:
        """(s, n, 2) angles the ball feels: the actuator's through the servo play, plus the lean.

        Backlash is the play operator ``b_k = clip(b_(k-1), x_k - p/2, x_k + p/2)``:
        the board keeps its angle while the actuator moves within the play ``p``,
        and is dragged along once it is taken up. Under a held command the
        actuator's rate is monotone over the step, so its angle ``x`` has at most
        one turning point, and the recursion has a closed form: with ``M`` and
        ``m`` the running maximum and minimum of ``x``, ``b = min(max(b_0, M -
        p/2), x + p/2)`` when ``x`` first rises (or is monotone) and ``b =
        max(min(b_0, m + p/2), x - p/2)`` when it first falls.
        """
        if truth.backlash is None:
            board = tilts
        else:
            half = 0.5 * truth.backlash
            b0 = self.board[alive]
            board = np.minimum(np.maximum(b0, np.maximum.accumulate(tilts, axis=0) - half), tilts + half)
            falls_first = tilts[0] < start
            if falls_first.any():
                falling = np.maximum(np.minimum(b0, np.minimum.accumulate(tilts, axis=0) + half), tilts - half)
                board = np.where(falls_first, falling, board)
            self.board[alive] = board[-1]
        return board if truth.tilt_offset is None else board + truth.tilt_offset

    def _free_paths(self, pos, vel, tilts, slope, h, model) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, n, 2) accelerations, velocities and positions at every sub-step, ignoring contacts.

        Gravity along the tilt is taken at every sub-step; the velocity-dependent
        drag (damping, rolling resistance) is frozen at the step's start
        velocity, a relative error of order damping x period (< 1 %).
        """
        acc = dynamics.ball_acceleration(vel, tilts, model, slope=slope)  # (s, n, 2)
        vels = vel + np.cumsum(acc, axis=0) * h
        return acc, vels, pos + np.cumsum(vels, axis=0) * h

    def _first_event(self, pos, paths, travel) -> np.ndarray:
        """(n,) first sub-step at which a ball's free path touches a wall, the
        border or a hole (``substeps`` where it touches nothing)."""
        grid = self.grid
        s = len(paths)
        i, j = grid.cells(pos)
        near_wall = grid.wall_clearance[i, j] < travel + 1e-3
        self.near_wall = near_wall
        near = near_wall | (grid.hole_clearance[i, j] < travel + 1e-3)
        first = np.where(near & (travel > grid.step_reach), 0, s)  # too fast for the step tables
        check = np.flatnonzero(near & (first == s))
        if len(check) == 0:
            return first
        # Triangle inequality: a ball whose exact clearance at the start exceeds
        # how far it moves in this step cannot touch anything.
        start = pos[check]
        step = paths[:, check] - start  # (s, m, 2)
        moved = np.sqrt((step * step).sum(axis=2).max(axis=0))  # (m,)
        cw = grid.step_walls[i[check], j[check]]  # (m, k)
        ch = grid.step_holes[i[check], j[check]]  # (m, kh)
        lo, hi, holes = grid.wall_lo[cw], grid.wall_hi[cw], grid.holes[ch]
        p0 = start[:, None]
        diff = p0 - np.minimum(np.maximum(p0, lo), hi)
        wall_gap = np.sqrt((diff * diff).sum(axis=2).min(axis=1)) - self.reach
        border_gap = (self.layout.centre_limit - np.abs(start)).min(axis=1)
        diff = p0 - holes
        hole_gap = np.sqrt((diff * diff).sum(axis=2).min(axis=1)) - self.layout.hole_radius
        close = np.flatnonzero(np.minimum(np.minimum(wall_gap, border_gap), hole_gap) <= moved)
        if len(close) == 0:
            return first
        check, lo, hi, holes = check[close], lo[close], hi[close], holes[close]
        path = paths[:, check, None, :]  # (s, m, 1, 2)
        diff = path - np.minimum(np.maximum(path, lo), hi)
        event = ((diff * diff).sum(axis=3) < self.reach**2).any(axis=2)  # (s, m)
        event |= (np.abs(path[:, :, 0]) > self.layout.centre_limit).any(axis=2)
        diff = path - holes
        event |= ((diff * diff).sum(axis=3) < self.layout.hole_radius**2).any(axis=2)
        hit = event.any(axis=0)
        first[check[hit]] = event[:, hit].argmax(axis=0)
        return first

    def _integrate_contacts(self, pos, vel, acc, h, lost, fast: bool) -> None:
        """Balls that meet a wall or hole this step, sub-step by sub-step from the
        first event, with the free path's accelerations.

        Candidate walls and holes come from the broad phase: once for the step
        (what a ball can reach in one control step), or at every sub-step when
        a ball is faster than the step tables allow (``fast``).
        """
        grid, e, mu = self.grid, self.config.restitution, self.config.wall_friction
        limit = self.layout.centre_limit
        radius = self.layout.hole_radius
        dv = acc * h
        for k in range(len(acc)):
            if k == 0 or fast:
                i, j = grid.cells(pos)
                cand = (grid.candidates if fast else grid.step_walls)[i, j]
                lo, hi = grid.wall_lo[cand], grid.wall_hi[cand]
                hole_xy = grid.holes[None] if fast else grid.holes[grid.step_holes[i, j]]
                any_hole = bool((hole_xy[..., 0] < grid.FAR).any())
            vel += dv[k]
            pos += vel * h
            if resolve_contacts(pos, vel, lo, hi, self.reach, limit, e, friction=mu):
                self.contacts += 1
            if any_hole:
                lost |= in_hole(hole_xy, radius, pos)

    def _actuators(self, u, rate, tilt, h, substeps, alive) -> tuple[np.ndarray, np.ndarray]:
        """Tilt at each sub-step under a held command, and the final actuator rate.

        The first-order lag has a closed form under a held command, so all
        sub-steps come from one vectorised expression. The angle limits clip
        the tilt sub-step by sub-step (the actuator stops at its limit); within
        one control step a tilt can meet at most one of its two limits, and a
        one-sided clip of a running sum has the closed form
        ``y = x - max(0, cummax(x - limit))`` (the Skorokhod reflection map).
        """
        decay = self._decay.get(substeps)
        if decay is None:
            keep = np.exp(-h / np.maximum(self.tau, 1e-9))
            decay = self._decay[substeps] = keep ** np.arange(1, substeps + 1)[:, None, None]  # (s, 1 or n, 2)
        if decay.shape[1] > 1 and not isinstance(alive, slice):
            decay = decay[:, alive]  # per-ball lags of the balls still running
        rates = u + (rate - u) * decay  # (s, n, 2)
        tilts = tilt + np.cumsum(rates, axis=0) * h
        lim = self.tilt_max
        if (np.abs(tilts) > lim).any():
            tilts -= np.maximum(np.maximum.accumulate(tilts - lim, axis=0), 0.0)
            tilts += np.maximum(np.maximum.accumulate(-lim - tilts, axis=0), 0.0)
        return tilts, rates[-1].copy()
