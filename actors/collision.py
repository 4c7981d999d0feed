"""Ball-wall and ball-hole contact for the simulator, with a grid broad phase.

Walls are capsules: an axis-aligned segment with the layout's half-thickness,
so the closest point of a wall to a ball is the ball centre clipped to the
segment's bounding box. The board's
border is a wall too. A precomputed grid gives, per cell, a lower bound on the
clearance to any wall or hole (so a ball far from everything skips contact
work) and a short list of candidate walls (so a ball near walls tests a few,
not all). Contacts push the ball out along the contact normal and reflect the
normal velocity with the coefficient of restitution; tangential velocity is
kept, so a collision never adds energy.
"""
from __future__ import annotations

import numpy as np

from common import segments
from common.layout import Layout


class CollisionGrid:
    """Broad-phase tables for one layout."""

    def __init__(self, layout: Layout, *, cell: float = 0.0025, substep_reach: float = 0.005):
        self.layout = layout
        self.cell = cell
        self.half_extent = layout.half_extent
        self.shape = (int(np.ceil(layout.width / cell)), int(np.ceil(layout.height / cell)))
        gx = -self.half_extent[0] + (np.arange(self.shape[0]) + 0.5) * cell
        gy = -self.half_extent[1] + (np.arange(self.shape[1]) + 0.5) * cell
        centres = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
        half_diag = cell * np.sqrt(0.5)
        r, h = layout.ball_radius, layout.wall_half_thickness
        walls = layout.wall_segments
        # One far-away degenerate wall pads the candidate lists.
        padded = np.concatenate([walls, [[1e3, 1e3, 1e3, 1e3]]], axis=0)
        self.wall_lo = np.minimum(padded[:, :2], padded[:, 2:])
        self.wall_hi = np.maximum(padded[:, :2], padded[:, 2:])
        border = np.min(self.half_extent - np.abs(centres), axis=1) - r
        if len(walls):
            d = segments.point_distance(centres, walls) - h - r
            near = d < half_diag + substep_reach
            k = max(1, int(near.sum(axis=1).max()))
            order = np.argsort(np.where(near, d, np.inf), axis=1)[:, :k]
            cand = np.where(np.take_along_axis(near, order, axis=1), order, len(walls))
            wall_gap = d.min(axis=1)
        else:
            cand = np.full((len(centres), 1), 0)
            wall_gap = np.full(len(centres), np.inf)
        self.candidates = cand.reshape(self.shape + (cand.shape[1],))
        self._last_cell = np.array(self.shape) - 1
        self.wall_clearance = (np.minimum(wall_gap, border) - half_diag).reshape(self.shape)
        """Lower bound, over the cell, of the gap between ball surface and the nearest wall or border."""
        if len(layout.holes):
            dh = np.linalg.norm(centres[:, None] - layout.holes[None], axis=2).min(axis=1) - layout.hole_radius
        else:
            dh = np.full(len(centres), np.inf)
        self.hole_clearance = (dh - half_diag).reshape(self.shape)
        """Lower bound, over the cell, of how far the ball centre is from falling into a hole."""

    def cells(self, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grid indices of (n, 2) positions, clipped to the board."""
        ij = ((pos + self.half_extent) * (1.0 / self.cell)).astype(np.intp)
        np.minimum(np.maximum(ij, 0, out=ij), self._last_cell, out=ij)
        return ij[:, 0], ij[:, 1]


def resolve_contacts(grid: CollisionGrid, pos: np.ndarray, vel: np.ndarray, restitution: float, iterations: int = 2) -> int:
    """Push balls out of walls and the border, in place; returns the contacts resolved.

    Each pass resolves the deepest wall contact of every ball; a ball touching
    two walls (a corner) is resolved again in the next pass.
    """
    layout = grid.layout
    reach = layout.ball_radius + layout.wall_half_thickness
    lim = grid.half_extent - layout.ball_radius
    contacts = 0
    active = np.arange(len(pos))
    for _ in range(iterations):
        p = pos[active]
        i, j = grid.cells(p)
        cand = grid.candidates[i, j]  # (n, k)
        diff = p[:, None] - np.minimum(np.maximum(p[:, None], grid.wall_lo[cand]), grid.wall_hi[cand])
        dist2 = (diff * diff).sum(axis=2)
        deepest = dist2.argmin(axis=1)
        rows = np.arange(len(p))
        d2 = dist2[rows, deepest]
        hit = np.flatnonzero(d2 < reach * reach)
        if len(hit) == 0:
            break
        d = np.sqrt(d2[hit])
        n = diff[hit, deepest[hit]] / np.maximum(d, 1e-12)[:, None]
        idx = active[hit]
        pos[idx] += n * (reach - d)[:, None]
        vn = (vel[idx] * n).sum(axis=1)
        vel[idx] -= ((1 + restitution) * np.minimum(vn, 0.0))[:, None] * n
        contacts += len(idx)
        active = idx
    over = np.abs(pos) > lim
    if over.any():
        np.minimum(np.maximum(pos, -lim, out=pos), lim, out=pos)
        outward = over & (vel * np.sign(pos) > 0)
        vel[outward] *= -restitution
        contacts += int(over.sum())
    return contacts


def in_hole(layout: Layout, pos: np.ndarray) -> np.ndarray:
    """Whether each ball centre lies within the hole radius of a hole centre."""
    if len(layout.holes) == 0:
        return np.zeros(len(pos), dtype=bool)
    d2 = np.sum((pos[:, None] - layout.holes[None]) ** 2, axis=2).min(axis=1)
    return d2 < layout.hole_radius**2
