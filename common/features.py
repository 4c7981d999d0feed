"""What the policy network sees: the state estimate, and optionally the board around the ball.

The expert's command depends on more than the 6-d estimate: on where the path
goes from the ball and on the holes it steers around (labeler/scene.py). A
hole a few millimetres off the path is a sharp feature in board coordinates,
which an MLP on normalised positions learns slowly; relative to the ball it
is a plain input. The input sets (``Architecture.features``):

* ``estimate``: the 6-d Kalman estimate (x, y, vx, vy, alpha, beta), the
  method's own network;
* ``path``: the estimate, then the ball-relative offsets of the path points
  ``PATH_AHEAD_M`` further along the path than the ball's projection (on the
  segments around the last waypoint reached, as the expert projects it),
  then the offsets of the ``NEAREST_HOLES`` nearest holes, nearest first;
* ``relative``: what does not name a board (issue 36): the estimate without
  the absolute position (vx, vy, alpha, beta), the ball-relative offsets of
  the path points ``RELATIVE_AHEAD_M`` ahead (0 is the ball's projection on
  the path, its offset from the path; 10 cm shows where the path turns), then
  the ``NEAREST_HOLES`` nearest holes. A network on these inputs can drive a
  board it was not trained on (:func:`board_free`); the other two sets hold
  absolute board coordinates and drive only their own board;
* ``relative-walls``: ``relative``, then the ball-relative offsets of the
  nearest points of the ``NEAREST_WALLS`` nearest walls (the board's edges
  among them), nearest first: the expert plans around the nearest walls too
  (labeler/scene.py). Computed in numpy for one state as for a batch (not
  compiled);
* ``relative-dense``: board-free as well, for a path that turns round the
  end of a wall: the estimate without x, y; the path points ``DENSE_AHEAD_M``
  ahead (0-15 cm, closer together near the ball); the four nearest holes. The
  set for boards a network never saw (docs/results.md, issue 36: the path 1
  and 2 cm ahead are the inputs its network leans on most);
* ``relative-rays``: ``relative-dense``, then the free distance from the ball
  to the first wall or board edge along ``RAYS`` directions, capped at
  ``RAY_MAX_M`` (what a range finder on the ball would read). Measured
  (issue 36): the rays did not add to ``relative-dense`` on the unseen hard
  board and lost on its mirror image, at three times its feature time.

Both the learner (on a whole dataset) and the actor (one state per control
step, in a few microseconds on plain floats) compute them from the estimate
and the last waypoint reached, with the same arithmetic::

    features = Features(layout, "path")
    x = features.batch(states, waypoints)       # (n, features.dim) float32
    x0 = features.one(state, waypoint)          # (features.dim,) float32, the same row
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common import layout as layouts
from common.geometry import BoardGeometry
from common.layout import Layout

ESTIMATE = "estimate"
PATH = "path"
RELATIVE = "relative"
RELATIVE_WALLS = "relative-walls"
RELATIVE_DENSE = "relative-dense"
RELATIVE_RAYS = "relative-rays"

PATH_AHEAD_M = (0.02, 0.05)
"""Arc lengths ahead of the ball's projection whose path points are inputs of ``path`` (m)."""
RELATIVE_AHEAD_M = (0.0, 0.02, 0.05, 0.10)
"""The same for ``relative`` (m): the projection itself first (the ball's offset from the path)."""
DENSE_AHEAD_M = (0.0, 0.01, 0.02, 0.03, 0.05, 0.075, 0.10, 0.15)
"""The same for ``relative-dense`` and ``relative-rays`` (m): the path's shape close to the ball, where it turns
round a wall end."""
NEAREST_HOLES = 2
"""Holes whose offsets are inputs of ``path``, ``relative`` and ``relative-walls``, nearest first."""
NEAREST_HOLES_DENSE = 4
"""The same for ``relative-dense`` and ``relative-rays``."""
NEAREST_WALLS = 2
"""Walls (the board's edges among them) whose nearest points are inputs of ``relative-walls``, nearest first."""
RAYS = 8
"""Directions in which ``relative-rays`` measures the free distance to the first wall or edge."""
RAY_MAX_M = 0.10
"""Free distances are capped here (m): a wall farther off does not steer the ball."""
GRID_M = 0.01
"""Cell size of the grid that keeps, per cell, the holes that can be the nearest (m)."""
NO_HOLE_M = 1.0
"""Where the missing holes lie of a board with fewer holes than an input set takes (m, far off any board)."""
BEHIND, AHEAD = 2, 3
"""Path segments before and after the last waypoint reached on which the ball is projected (as the expert)."""

STATE_DIM = 6
CHUNK = 65536
"""Rows per vectorised pass of :meth:`Features.batch` (bounds its memory on a million states)."""


@dataclass(frozen=True)
class InputSet:
    """What one input set holds, in the row's order: estimate, path points, holes, walls, free distances."""

    board_free: bool
    """No absolute position: the estimate's x, y are left out and every other input is relative to the ball."""
    ahead_m: tuple[float, ...] = ()
    holes: int = 0
    walls: int = 0
    rays: int = 0

    @property
    def first(self) -> int:
        """Estimate entries left out at the front (2: x, y for a board-free set)."""
        return 2 if self.board_free else 0

    @property
    def dim(self) -> int:
        return STATE_DIM - self.first + 2 * len(self.ahead_m) + 2 * self.holes + 2 * self.walls + self.rays


SETS = {
    ESTIMATE: InputSet(board_free=False),
    PATH: InputSet(board_free=False, ahead_m=PATH_AHEAD_M, holes=NEAREST_HOLES),
    RELATIVE: InputSet(board_free=True, ahead_m=RELATIVE_AHEAD_M, holes=NEAREST_HOLES),
    RELATIVE_WALLS: InputSet(board_free=True, ahead_m=RELATIVE_AHEAD_M, holes=NEAREST_HOLES, walls=NEAREST_WALLS),
    RELATIVE_DENSE: InputSet(board_free=True, ahead_m=DENSE_AHEAD_M, holes=NEAREST_HOLES_DENSE),
    RELATIVE_RAYS: InputSet(board_free=True, ahead_m=DENSE_AHEAD_M, holes=NEAREST_HOLES_DENSE, rays=RAYS),
}
NAMES = tuple(SETS)
BOARD_FREE = tuple(n for n, spec in SETS.items() if spec.board_free)
"""Input sets that hold no absolute board coordinate: their networks may drive any board."""


def dim(name: str) -> int:
    """Inputs of the network for the input set ``name``."""
    return SETS[check(name)].dim


def ahead_m(name: str) -> tuple[float, ...]:
    """Arc lengths ahead of the ball's projection whose path points are inputs of ``name`` (m; none for ``estimate``)."""
    return SETS[check(name)].ahead_m


def board_free(name: str) -> bool:
    """Whether the input set ``name`` names no board (no absolute position), so that its network may drive any."""
    return SETS[check(name)].board_free


def spec(name: str) -> InputSet:
    """What the input set ``name`` holds."""
    return SETS[check(name)]


def check(name: str) -> str:
    if name not in SETS:
        raise ValueError(f"features: unknown input set {name!r}; choose one of {list(SETS)}")
    return name


class Features:
    """The network's inputs for states of one board."""

    def __init__(self, layout: Layout | None, name: str = ESTIMATE, *, board: str | None = None):
        """``layout`` defaults to the built-in board called ``board``."""
        self.name = check(name)
        self.spec = SETS[name]
        self.dim = self.spec.dim
        self.ahead = self.spec.ahead_m
        """Arc lengths ahead whose path points are inputs (m)."""
        self.first = self.spec.first
        """Estimate entries left out at the front (2: x, y for a board-free set)."""
        self.n_holes = self.spec.holes
        if name == ESTIMATE:
            return
        if layout is None and board is not None:
            try:
                layout = layouts.load(board)
            except layouts.LayoutError:
                raise ValueError(f"features: the {name!r} input set needs the layout of board {board!r}, which is "
                                 "not built in; pass its layout file (--layout FILE)") from None
        if layout is None:
            raise ValueError(f"features: the {name!r} input set needs the board's layout")
        self.geometry = BoardGeometry(layout)
        g = self.geometry
        far = [(NO_HOLE_M, NO_HOLE_M)] * max(0, self.n_holes - len(layout.holes))
        self._holes = [tuple(map(float, h)) for h in layout.holes] + far
        self._grid_origin = -np.asarray(layout.half_extent, float) - GRID_M
        self._grid = self._hole_grid()
        self._n_segments = len(g.path)
        self._walls = _wall_rows(layout) if self.spec.walls else None
        self._boxes = _obstacle_boxes(layout) if self.spec.rays else None

    # -- a whole dataset ---------------------------------------------------
    def batch(self, states: np.ndarray, waypoints: np.ndarray) -> np.ndarray:
        """(n, dim) float32 inputs for (n, 6) states and their (n,) last waypoints (-1: unknown, whole path)."""
        states = np.asarray(states, np.float32).reshape(-1, STATE_DIM)
        if self.name == ESTIMATE:
            return states.copy()
        waypoints = np.broadcast_to(np.asarray(waypoints, np.int64), (len(states),))
        if len(states) > CHUNK:
            return np.concatenate([self.batch(states[i : i + CHUNK], waypoints[i : i + CHUNK])
                                   for i in range(0, len(states), CHUNK)])
        n, g = len(states), self.geometry
        pos = states[:, :2].astype(np.float64)
        s0 = np.empty(n)
        known = waypoints >= 0
        last = self._n_segments
        if known.any():
            first = np.clip(waypoints[known] - BEHIND, 0, last - 1)
            end = np.minimum(waypoints[known] + AHEAD, last)
            cand = np.minimum(first[:, None] + np.arange(BEHIND + AHEAD), last - 1)
            s0[known] = self._nearest_arc(pos[known], cand, cand < end[:, None])
        if (~known).any():
            cand = np.broadcast_to(np.arange(last), ((~known).sum(), last))
            s0[~known] = self._nearest_arc(pos[~known], cand, np.ones(cand.shape, bool))
        out = [states[:, self.first :].astype(np.float64)]
        for ahead in self.ahead:
            out.append(g.point_at(s0 + ahead) - pos)
        holes = np.asarray(self._holes)
        rel = holes[None] - pos[:, None]
        nearest = np.argsort((rel**2).sum(axis=2), axis=1, kind="stable")[:, : self.n_holes]
        out.append(np.take_along_axis(rel, nearest[..., None], axis=1).reshape(n, 2 * self.n_holes))
        if self._walls is not None:
            out.append(self._nearest_walls(pos))
        if self._boxes is not None:
            out.append(free_distances(pos, self._boxes))
        return np.concatenate(out, axis=1).astype(np.float32)

    def _nearest_walls(self, pos: np.ndarray) -> np.ndarray:
        """(n, 2 * walls) offsets from each point to the nearest points of its nearest walls, nearest first."""
        a, d, length_sq = self._walls
        t = np.clip(((pos[:, None, :] - a[None]) * d[None]).sum(axis=2) / length_sq[None], 0.0, 1.0)
        rel = a[None] + t[..., None] * d[None] - pos[:, None, :]
        nearest = np.argsort((rel**2).sum(axis=2), axis=1, kind="stable")[:, : self.spec.walls]
        return np.take_along_axis(rel, nearest[..., None], axis=1).reshape(len(pos), 2 * self.spec.walls)

    def _nearest_arc(self, pos: np.ndarray, cand: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Arc length of each point's nearest projection on its valid candidate segments (first of equals)."""
        s, d, _ = self.geometry.project_on(pos, cand)
        d = np.where(valid, d, np.inf)
        return s[np.arange(len(pos)), np.argmin(d, axis=1)]

    # -- one control step --------------------------------------------------
    def one(self, state: np.ndarray, waypoint: int) -> np.ndarray:
        """(dim,) float32 inputs for one state, on plain floats (a control step's budget is microseconds)."""
        state = np.asarray(state, np.float32)
        if self.name == ESTIMATE:
            return state
        x, y = float(state[0]), float(state[1])
        if waypoint < 0:
            first, end = 0, self._n_segments
        else:
            first = min(max(waypoint - BEHIND, 0), self._n_segments - 1)
            end = min(waypoint + AHEAD, self._n_segments)
        s0 = self.geometry.nearest_arc_length((x, y), first, end)
        out = state.tolist()[self.first :]
        for ahead in self.ahead:
            px, py = self.geometry.point_at_arc_length(s0 + ahead)
            out += (px - x, py - y)
        best = sorted(((hx - x) ** 2 + (hy - y) ** 2, hx - x, hy - y) for hx, hy in self._candidates(x, y))[: self.n_holes]
        for _, dx, dy in best:
            out += (dx, dy)
        if self._walls is not None:
            out += self._nearest_walls(np.array([[x, y]])).ravel().tolist()
        if self._boxes is not None:
            out += free_distances(np.array([[x, y]]), self._boxes).ravel().tolist()
        return np.asarray(out, np.float32)

    def _hole_grid(self) -> list[list[list[tuple[float, float]]]]:
        """Per cell of ``GRID_M``: the holes that can be among the nearest for some point of the cell.

        For a point within ``r`` (half the cell's diagonal) of the cell's centre every hole's distance is
        its distance from the centre within ``r``, so a hole more than ``2 r`` farther from the centre than
        the set's last nearest hole (its ``holes``-th) is never among the point's nearest.
        """
        holes = np.asarray(self._holes)
        cells = np.ceil((-2 * self._grid_origin) / GRID_M).astype(int) + 1
        r = GRID_M * np.sqrt(0.5)
        grid = []
        for i in range(cells[0]):
            column = []
            for j in range(cells[1]):
                centre = self._grid_origin + (np.array([i, j]) + 0.5) * GRID_M
                d = np.linalg.norm(holes - centre, axis=1)
                bound = np.sort(d)[self.n_holes - 1] + 2 * r
                column.append([self._holes[k] for k in np.flatnonzero(d <= bound + 1e-12)])
            grid.append(column)
        return grid

    def _candidates(self, x: float, y: float) -> list[tuple[float, float]]:
        """The holes that can be the nearest to (x, y): its grid cell's, or all of them off the grid."""
        i = int((x - self._grid_origin[0]) // GRID_M)
        j = int((y - self._grid_origin[1]) // GRID_M)
        if 0 <= i < len(self._grid) and 0 <= j < len(self._grid[0]):
            return self._grid[i][j]
        return self._holes


def _wall_rows(layout: Layout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every wall's centre line and the board's four edges as (start, direction, squared length) rows."""
    hx, hy = (float(v) for v in layout.half_extent)
    edges = np.array([[-hx, -hy, hx, -hy], [-hx, hy, hx, hy], [-hx, -hy, -hx, hy], [hx, -hy, hx, hy]])
    seg = np.concatenate([np.asarray(layout.wall_segments, float).reshape(-1, 4), edges])
    a, d = seg[:, :2], seg[:, 2:] - seg[:, :2]
    return a, d, np.maximum((d**2).sum(axis=1), 1e-18)


def _obstacle_boxes(layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """Every wall's rectangle and four slabs beyond the board's edges, as (lo, hi) corners, each (m, 2)."""
    hx, hy = (float(v) for v in layout.half_extent)
    far = 1.0
    edges = np.array([[-hx - far, -hy - far, -hx, hy + far], [hx, -hy - far, hx + far, hy + far],
                      [-hx - far, -hy - far, hx + far, -hy], [-hx - far, hy, hx + far, hy + far]])
    boxes = np.concatenate([np.asarray(layout.wall_boxes, float).reshape(-1, 4), edges])
    return boxes[:, :2], boxes[:, 2:]


RAY_ROWS = 2048
"""Rows per block of :func:`free_distances` (bounds its memory)."""
RAY_DIRECTIONS = np.stack([np.cos(np.pi / RAYS * (2 * np.arange(RAYS) + 1)),
                           np.sin(np.pi / RAYS * (2 * np.arange(RAYS) + 1))], axis=1)
"""Unit directions of the free-distance rays: half a step off the board's axes (no component is zero), so
that the set maps onto itself under a mirror image or a quarter turn of the board."""


def free_distances(pos: np.ndarray, boxes: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """(n, RAYS) distance from each point along each ray to the first wall or edge, capped at ``RAY_MAX_M``.

    A ray from p along d meets the box [lo, hi] for t in [max over axes of the entry, min of the exit]
    (slab test); a point inside a box is at distance 0. Rows go in blocks of ``RAY_ROWS``, each against
    every box at once (one control step is one small block).
    """
    lo, hi = boxes
    inv = 1.0 / RAY_DIRECTIONS  # (RAYS, 2), no zero component
    out = np.empty((len(pos), RAYS))
    for i in range(0, len(pos), RAY_ROWS):
        p = pos[i : i + RAY_ROWS, None, None, :]  # (n, 1, 1, 2) against (1, RAYS, m, 2)
        t0 = (lo[None, None] - p) * inv[None, :, None]
        t1 = (hi[None, None] - p) * inv[None, :, None]
        enter = np.minimum(t0, t1).max(axis=3)
        leave = np.maximum(t0, t1).min(axis=3)
        t = np.where((enter <= leave) & (leave >= 0.0), np.maximum(enter, 0.0), np.inf)
        out[i : i + RAY_ROWS] = np.minimum(t.min(axis=2), RAY_MAX_M)
    return out
