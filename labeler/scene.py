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

BEHIND = 2
"""Path segments before the last waypoint reached on which the ball may be projected."""
FAR = 10.0
"""Coordinate of the padding obstacles (m): far outside any board."""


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
    """(stages + 1, 2) reference positions along the path, one per stage."""
    target_waypoint: int
    """Index of the waypoint the plan heads for."""


class SceneBuilder:
    """Picks obstacles and lays out the reference for states on one board."""

    def __init__(self, geometry: BoardGeometry, *, n_holes: int, n_walls_h: int, n_walls_v: int):
        self.geometry = geometry
        self.n_holes, self.n_walls_h, self.n_walls_v = n_holes, n_walls_h, n_walls_v

    def obstacles(self, position: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The nearest holes, horizontal and vertical walls to ``position``, in board order."""
        g, lay = self.geometry, self.geometry.layout
        holes = _padded(lay.holes, np.sort(g.nearest_holes(position, self.n_holes)), self.n_holes, [FAR, FAR])
        walls_h = _padded(lay.walls_h, np.sort(g.nearest_walls_h(position, self.n_walls_h)), self.n_walls_h, [FAR, FAR + 0.01, FAR])
        walls_v = _padded(lay.walls_v, np.sort(g.nearest_walls_v(position, self.n_walls_v)), self.n_walls_v, [FAR, FAR + 0.01, FAR])
        return holes, walls_h, walls_v

    def reference(self, position: np.ndarray, waypoint: int, lookahead: int, speed: float, dt: float, stages: int) -> tuple[np.ndarray, int]:
        """Points along the path from the ball's projection, advancing ``speed * dt``
        per stage and stopping ``lookahead`` waypoints past the ball's segment.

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
        arcs = np.minimum(s0 + speed * dt * np.arange(stages + 1), s_end)
        return g.point_at(arcs), target

    def scene(self, position: np.ndarray, waypoint: int, *, lookahead: int, speed: float, dt: float, stages: int) -> Scene:
        holes, walls_h, walls_v = self.obstacles(position)
        ref, target = self.reference(position, waypoint, lookahead, speed, dt, stages)
        return Scene(holes, walls_h, walls_v, ref, target)


def _padded(rows: np.ndarray, idx: np.ndarray, k: int, pad: list[float]) -> np.ndarray:
    out = np.tile(np.asarray(pad, dtype=float), (k, 1))
    out[: len(idx)] = rows[idx]
    return out
