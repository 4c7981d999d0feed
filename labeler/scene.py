"""What the planner sees around one state: the nearest obstacles and the reference.

The obstacle sets are kept in board order rather than distance order, so that
consecutive states of an episode usually give the solver the same rows in the
same places (a warm start then carries over the right multipliers). Boards
with fewer obstacles than the planner expects are padded with obstacles far
off the board, which constrain nothing.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.geometry import BoardGeometry
from labeler.config import check_corner_slowing

BEHIND = 2
"""Path segments before the last waypoint reached on which the ball may be projected."""
FAR = 10.0
"""Coordinate of the padding obstacles (m): far outside any board."""
ALONG_STRIDE = 4
"""Every this many-th reference point (and the last) is one the obstacles along the reference are measured from:
a few millimetres apart, the plan's fine stages 1 mm."""
PACE_GRID_M = 5e-4
"""Spacing of the arc lengths at which a slowing reference's clock is tabulated (m)."""


@dataclass(frozen=True, eq=False)
class Scene:
    """Parameters of one plan besides the initial state."""

    holes: np.ndarray
    """(n_holes, 2) hole centres."""
    walls_h: np.ndarray
    """(n_walls_h, 3) horizontal walls ``[x_start, x_end, y]``."""
    walls_v: np.ndarray
    """(n_walls_v, 3) vertical walls ``[y_start, y_end, x]``."""
    reference: np.ndarray
    """(stages + 1, 2) reference positions along the path, one per stage boundary."""
    target_waypoint: int
    """Index of the waypoint the plan heads for."""


class SceneBuilder:
    """Picks obstacles and lays out the reference for states on one board."""

    def __init__(self, geometry: BoardGeometry, *, n_holes: int, n_walls_h: int, n_walls_v: int,
                 corner_speed: float = 1.0, corner_ramp_m: float = 0.02, corner_ramp_after_m: float | None = None):
        self.geometry = geometry
        self.n_holes, self.n_walls_h, self.n_walls_v = n_holes, n_walls_h, n_walls_v
        self.pace = None if corner_speed == 1.0 else CornerPace(
            geometry, corner_speed, corner_ramp_m, corner_ramp_m if corner_ramp_after_m is None else corner_ramp_after_m)
        """How the reference slows at the path's corners (None: it keeps its speed)."""
        self._hole_x, self._hole_y = (geometry.layout.holes[:, i : i + 1] for i in range(2))
        self._box_x0, self._box_y0, self._box_x1, self._box_y1 = (geometry.boxes[:, i : i + 1] for i in range(4))

    def obstacles(self, position: np.ndarray, along: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The nearest holes, horizontal and vertical walls to ``position``, in board order; with ``along``
        ((n, 2) points, the reference path), nearest to ``position`` or to any of those points."""
        g, lay = self.geometry, self.geometry.layout
        if along is None:
            picks = (g.nearest_holes(position, self.n_holes), g.nearest_walls_h(position, self.n_walls_h),
                     g.nearest_walls_v(position, self.n_walls_v))
        else:
            points = np.vstack([np.reshape(position, (1, 2)), along[::ALONG_STRIDE], along[-1:]])
            x, y = points[:, 0], points[:, 1]
            holes_d = (self._hole_x - x) ** 2 + (self._hole_y - y) ** 2  # squared: the same order
            gap_x = np.maximum(np.maximum(self._box_x0 - x, x - self._box_x1), 0.0)
            gap_y = np.maximum(np.maximum(self._box_y0 - y, y - self._box_y1), 0.0)
            walls_d = (gap_x * gap_x + gap_y * gap_y).min(axis=1)
            picks = (_nearest(holes_d.min(axis=1), self.n_holes), _nearest(walls_d[: g.n_h], self.n_walls_h),
                     _nearest(walls_d[g.n_h :], self.n_walls_v))
        holes = _padded(lay.holes, np.sort(picks[0]), self.n_holes, [FAR, FAR])
        walls_h = _padded(lay.walls_h, np.sort(picks[1]), self.n_walls_h, [FAR, FAR + 0.01, FAR])
        walls_v = _padded(lay.walls_v, np.sort(picks[2]), self.n_walls_v, [FAR, FAR + 0.01, FAR])
        return holes, walls_h, walls_v

    def reference(self, position: np.ndarray, waypoint: int, lookahead: int, speed: float, dt: float, stages: int,
                  periods: np.ndarray | None = None) -> tuple[np.ndarray, int]:
        """Points along the path from the ball's projection, advancing ``speed * dt``
        per control period (slower near the corners, with a :class:`CornerPace`) and stopping ``lookahead``
        waypoints past the ball's segment: one per stage boundary, ``stages + 1`` of them, ``periods`` (the
        control periods from the start to each, default ``0 .. stages``) apart.

        The ball is projected on the segments from ``BEHIND`` before the last
        waypoint reached to ``lookahead`` after it, and the nearest projection
        wins: the waypoint reached comes from a tracker on a noisy estimate, and
        a reference that starts ahead of the ball would make the plan rush to
        catch up.
        """
        g = self.geometry
        last = len(g.cumulative) - 1
        first = min(max(waypoint - BEHIND, 0), len(g.path) - 1)
        end = min(max(waypoint, 0) + lookahead, len(g.path))
        s, d, _ = g.project(position, first, end)
        nearest = int(np.argmin(d))
        target = min(first + nearest + lookahead, last)
        s_end = g.cumulative[target]
        s0 = min(float(s[nearest]), s_end)
        steps = np.arange(stages + 1) if periods is None else np.asarray(periods)
        travel = speed * dt * steps
        arcs = s0 + travel if self.pace is None else self.pace.arcs(s0, travel)
        return g.point_at(np.minimum(arcs, s_end)), target

    def scene(self, position: np.ndarray, waypoint: int, *, lookahead: int, speed: float, dt: float, stages: int,
              periods: np.ndarray | None = None, along_reference: bool = False) -> Scene:
        """The reference and the obstacles nearest to ``position`` (and to the reference, with ``along_reference``)."""
        ref, target = self.reference(position, waypoint, lookahead, speed, dt, stages, periods)
        holes, walls_h, walls_v = self.obstacles(position, ref if along_reference else None)
        return Scene(holes, walls_h, walls_v, ref, target)


class CornerPace:
    """A reference that slows at the path's corners: at a waypoint where the path turns by ``theta`` its speed is
    ``1 - (1 - corner_speed) * min(theta / 90 deg, 1)`` of the full speed, back to the full speed linearly within
    ``ramp_m`` before the corner and ``after_m`` after it (0: the full speed at once past the corner); the slowest
    corner wins where two are closer than that.

    The reference then moves by a clock: ``tau(s)``, the integral of ``1 / pace`` along the path (metres at full
    speed), tabulated every :data:`PACE_GRID_M`; a reference point ``travel`` full-speed metres after arc ``s0``
    lies where ``tau`` has grown by ``travel``.
    """

    def __init__(self, geometry: BoardGeometry, corner_speed: float, ramp_m: float, after_m: float):
        check_corner_slowing(corner_speed, ramp_m, after_m)
        unit = geometry.direction / np.sqrt(geometry.length_sq)[:, None]
        cosine = np.clip((unit[:-1] * unit[1:]).sum(axis=1), -1.0, 1.0)
        turn = np.minimum(np.arccos(cosine) / (np.pi / 2), 1.0)
        slowest = 1.0 - (1.0 - corner_speed) * turn
        corners = np.asarray(geometry.cumulative[1:-1], float)
        self.s = np.linspace(0.0, geometry.length, int(np.ceil(geometry.length / PACE_GRID_M)) + 1)
        past = self.s[:, None] - corners[None, :]
        beyond = np.where(past > 0, 1.0, 0.0) if after_m == 0.0 else past / after_m
        near = np.minimum(np.where(past < 0, -past / ramp_m, beyond), 1.0)
        pace = (slowest[None, :] + (1.0 - slowest[None, :]) * near).min(axis=1, initial=1.0)
        self.pace = pace
        """The reference's speed at each tabulated arc length, a fraction of the full speed."""
        step = np.diff(self.s) * 0.5 * (1.0 / pace[1:] + 1.0 / pace[:-1])
        self.tau = np.concatenate([[0.0], np.cumsum(step)])

    def arcs(self, s0: float, travel: np.ndarray) -> np.ndarray:
        """Arc lengths reached from ``s0`` after ``travel`` metres at full speed (past the path's end: its end)."""
        return np.interp(np.interp(s0, self.s, self.tau) + travel, self.tau, self.s)


def _nearest(d: np.ndarray, k: int) -> np.ndarray:
    """Indices of the ``k`` smallest of ``d`` (all of them when there are fewer)."""
    return np.argsort(d, kind="stable")[:k]


def _padded(rows: np.ndarray, idx: np.ndarray, k: int, pad: list[float]) -> np.ndarray:
    out = np.tile(np.asarray(pad, dtype=float), (k, 1))
    out[: len(idx)] = rows[idx]
    return out
