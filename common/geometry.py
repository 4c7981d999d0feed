"""Geometry queries on a board that the MPC, the simulator and the evaluation share.

* the K nearest holes, horizontal walls and vertical walls to a point;
* line of sight (does a straight move cross a wall?);
* progress along the reference path: the last waypoint reached and the fraction
  of the path length covered, where a jump through a wall counts no progress.
"""
from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from common import segments
from common.layout import Layout


@dataclass(frozen=True)
class Progress:
    """Where a ball stands on the reference path."""

    last_waypoint: int
    """Index of the last waypoint reached (0 at the start)."""
    arc_length: float
    """Metres of path covered."""
    fraction: float
    """``arc_length`` over the path length, 0 to 1."""


class BoardGeometry:
    """Precomputed arrays for fast queries on one layout."""

    def __init__(self, layout: Layout):
        self.layout = layout
        self.walls = layout.wall_segments
        self.boxes = layout.wall_boxes
        self._box_lo, self._box_hi = self.boxes[:, :2], self.boxes[:, 2:]
        self.n_h = len(layout.walls_h)
        self.holes = layout.holes
        wp = layout.waypoints
        self.path = np.concatenate([wp[:-1], wp[1:]], axis=1)
        self.cumulative = layout.cumulative_length
        self.direction = self.path[:, 2:] - self.path[:, :2]
        self.segment_length = np.linalg.norm(self.direction, axis=1)
        self.length_sq = np.maximum(self.segment_length**2, 1e-18)
        self.length = layout.path_length

    # -- nearest obstacles -------------------------------------------------
    def nearest_holes(self, point: np.ndarray, k: int) -> np.ndarray:
        """Indices of the ``k`` holes closest to ``point``, nearest first."""
        return _k_nearest(np.linalg.norm(self.holes - point, axis=1), k)

    def nearest_walls_h(self, point: np.ndarray, k: int) -> np.ndarray:
        """Indices into ``layout.walls_h`` of the ``k`` closest horizontal walls."""
        d = segments.point_box_distance(point, self.boxes[: self.n_h])[0]
        return _k_nearest(d, k)

    def nearest_walls_v(self, point: np.ndarray, k: int) -> np.ndarray:
        """Indices into ``layout.walls_v`` of the ``k`` closest vertical walls."""
        d = segments.point_box_distance(point, self.boxes[self.n_h :])[0]
        return _k_nearest(d, k)

    def wall_clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance from each point's centre to the nearest wall surface or border."""
        points = np.atleast_2d(points)
        border = np.min(self.layout.half_extent - np.abs(points), axis=1)
        if len(self.walls) == 0:
            return border
        d = segments.point_box_distance(points, self.boxes).min(axis=1)
        return np.minimum(d, border)

    # -- line of sight -----------------------------------------------------
    def crosses_wall(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Whether each straight move ``a[i] -> b[i]`` passes through a wall's body
        (its box, :attr:`Layout.wall_boxes`), by the slab method."""
        a = np.atleast_2d(a)
        b = np.atleast_2d(b)
        out = np.zeros(len(a), dtype=bool)
        if len(self.walls) == 0 or len(a) == 0:
            return out
        # Broad phase: only walls whose box overlaps the move's bounding box.
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        overlap = ((lo[:, None] <= self._box_hi) & (hi[:, None] >= self._box_lo)).all(axis=2)  # (n, walls)
        move, wall = np.nonzero(overlap)
        if len(move):
            hits = segments.hits_boxes(a[move], b[move], self._box_lo[wall][:, None], self._box_hi[wall][:, None])[:, 0]
            out[move[hits]] = True
        return out

    # -- progress ----------------------------------------------------------
    def project(self, point: np.ndarray, first: int = 0, last: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc length, distance and foot point of one ``point`` on path segments [first, last)."""
        cand = np.arange(len(self.path))[first:last][None]
        s, d, foot = self.project_on(np.atleast_2d(point), cand)
        return s[0], d[0], foot[0]

    def nearest_arc_length(self, point: np.ndarray, first: int = 0, last: int | None = None) -> float:
        """Arc length of ``point``'s nearest projection on path segments [first, last), on plain floats.

        The same as the nearest of :meth:`project`, for one point on a few segments in a control loop, where
        numpy's per-call overhead costs more than the arithmetic (3 us against 12 us for six segments).
        """
        x, y = float(point[0]), float(point[1])
        best_d2, best_s = float("inf"), 0.0
        for ax, ay, dx, dy, length_sq, start, length in self._segment_rows[first:last]:
            t = min(max(((x - ax) * dx + (y - ay) * dy) / length_sq, 0.0), 1.0)
            ox, oy = x - ax - t * dx, y - ay - t * dy
            d2 = ox * ox + oy * oy
            if d2 < best_d2:
                best_d2, best_s = d2, start + t * length
        return best_s

    def point_at_arc_length(self, arc: float) -> tuple[float, float]:
        """The path's point at arc length ``arc`` (clipped to the path), on plain floats: :meth:`point_at`
        for one arc length in a control loop."""
        arc = min(max(float(arc), 0.0), self._arc_list[-1])
        i = min(max(bisect_right(self._arc_list, arc) - 1, 0), len(self._segment_rows) - 1)
        ax, ay, dx, dy, length_sq, start, _ = self._segment_rows[i]
        t = min((arc - start) / math.sqrt(length_sq), 1.0)
        return ax + t * dx, ay + t * dy

    @cached_property
    def _arc_list(self) -> list[float]:
        return [float(c) for c in self.cumulative]

    @cached_property
    def _segment_rows(self) -> list[tuple[float, ...]]:
        """Per path segment: start x, y, direction x, y, squared length, arc length at its start, length."""
        return [tuple(map(float, row)) for row in np.column_stack(
            [self.path[:, :2], self.direction, self.length_sq, self.cumulative[:-1], self.segment_length])]

    def project_on(self, points: np.ndarray, cand: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Project (n, 2) points on the (n, w) path segments ``cand``.

        Returns the (n, w) arc lengths and distances and the (n, w, 2) foot points.
        """
        a, ab = self.path[cand, :2], self.direction[cand]
        rel = points[:, None] - a
        t = np.minimum(np.maximum((rel * ab).sum(axis=2) / self.length_sq[cand], 0.0), 1.0)
        off = rel - t[..., None] * ab
        dist = np.sqrt((off * off).sum(axis=2))
        return self.cumulative[cand] + t * self.segment_length[cand], dist, points[:, None] - off

    def window(self, start: np.ndarray, size: int) -> np.ndarray:
        """(n, size) path segment indices from each ``start`` on, clipped to the last segment."""
        return np.minimum(np.asarray(start)[:, None] + np.arange(size), len(self.path) - 1)

    def point_at(self, arc: np.ndarray) -> np.ndarray:
        """(n, 2) points of the path at arc lengths ``arc`` (clipped to the path)."""
        arc = np.clip(np.asarray(arc, dtype=float), 0.0, self.length)
        i = np.clip(np.searchsorted(self.cumulative, arc, side="right") - 1, 0, len(self.path) - 1)
        t = np.minimum((arc - self.cumulative[i]) / np.sqrt(self.length_sq[i]), 1.0)
        return self.path[i, :2] + t[..., None] * self.direction[i]


class PathTracker:
    """Monotonic progress of ``n`` balls along the path (vectorised).

    Each update projects every ball on the path segments from its current one
    to ``window`` ahead; the ball's place is its nearest projection (within
    ``corridor`` metres), and progress is the furthest place so far. Taking
    the nearest, not the furthest, projection keeps a ball on a zigzag leg
    from being credited with the next leg that passes close by. A projection
    on a new segment must be in line of sight of the ball, and a move since
    the last update that crosses a wall counts no progress (``check_jumps``,
    for all balls or as a per-ball mask: the simulator's true state never
    tunnels, so its rows may skip the test).
    """

    def __init__(self, geometry: BoardGeometry, n: int = 1, *, window: int = 4, corridor: float = 0.03, check_jumps: bool | np.ndarray = True):
        self.geometry = geometry
        self.check_jumps = np.broadcast_to(np.asarray(check_jumps, dtype=bool), (n,)).copy()
        self.window = window
        self.corridor = corridor
        self.reset(np.tile(geometry.layout.start, (n, 1)))

    def reset(self, positions: np.ndarray) -> None:
        positions = np.atleast_2d(np.asarray(positions, dtype=float))
        n = len(positions)
        self.arc_length = np.zeros(n)
        self.segment = np.zeros(n, dtype=int)
        self.previous = positions.copy()

    def place(self, positions: np.ndarray) -> None:
        """Start each ball's progress at its projection on the nearest path segment."""
        g = self.geometry
        positions = np.atleast_2d(np.asarray(positions, dtype=float))
        self.reset(positions)
        cand = np.broadcast_to(np.arange(len(g.path)), (len(positions), len(g.path)))
        s, dist, _ = g.project_on(positions, cand)
        best = np.argmin(dist, axis=1)
        rows = np.arange(len(positions))
        self.arc_length = s[rows, best]
        self.segment = best

    def update(self, positions: np.ndarray) -> None:
        g = self.geometry
        pos = np.atleast_2d(np.asarray(positions, dtype=float))
        cand = g.window(self.segment, self.window)
        s, dist, foot = g.project_on(pos, cand)
        ok = dist < self.corridor
        if self.check_jumps.any():
            # Crossing a wall needs a move of at least the wall's thickness.
            step = pos - self.previous
            far = (step * step).sum(axis=1) > (2 * g.layout.wall_half_thickness) ** 2
            moved = np.flatnonzero(far & self.check_jumps)
            if len(moved):
                ok[moved[g.crosses_wall(self.previous[moved], pos[moved])]] = False
            self.previous = pos.copy()
        best = np.argmin(np.where(ok, dist, np.inf), axis=1)
        rows = np.arange(len(pos))
        take = ok[rows, best] & (s[rows, best] > self.arc_length)
        new_seg = take & (cand[rows, best] != self.segment)
        if new_seg.any():
            idx = np.flatnonzero(new_seg)
            take[idx[g.crosses_wall(pos[idx], foot[idx, best[idx]])]] = False
        self.arc_length[take] = s[rows[take], best[take]]
        self.segment[take] = cand[rows[take], best[take]]

    @property
    def last_waypoint(self) -> np.ndarray:
        """(n,) index of the last waypoint reached."""
        cum = self.geometry.cumulative
        return np.clip(np.searchsorted(cum, self.arc_length + 1e-9, side="right") - 1, 0, len(cum) - 1)

    @property
    def fraction(self) -> np.ndarray:
        """(n,) fraction of the path length covered, 0 to 1."""
        if not self.geometry.length:
            return np.ones_like(self.arc_length)
        return np.minimum(self.arc_length / self.geometry.length, 1.0)

    def progress(self, i: int = 0) -> Progress:
        """Progress of ball ``i``."""
        return Progress(int(self.last_waypoint[i]), float(self.arc_length[i]), float(self.fraction[i]))


def _k_nearest(d: np.ndarray, k: int) -> np.ndarray:
    k = min(k, len(d))
    if k == 0:
        return np.zeros(0, dtype=int)
    idx = np.argpartition(d, k - 1)[:k] if k < len(d) else np.arange(len(d))
    return idx[np.argsort(d[idx])]
