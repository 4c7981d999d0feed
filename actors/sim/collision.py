"""Ball-wall and ball-hole contact for the simulator, with a grid broad phase.

Walls are the layout's rectangles (:attr:`common.layout.Layout.wall_boxes`),
so the closest point of a wall to a ball is the ball centre clipped to the
box; a ball touches a wall when that point is within its radius. The board's
border is a wall too. A precomputed grid gives, per cell, a lower bound on the
clearance to any wall or hole (so a ball far from everything skips contact
work) and a short list of candidate walls (so a ball near walls tests a few,
not all). Contacts push the ball out along the contact normal and reflect the
normal velocity with the coefficient of restitution; the tangential velocity
is slowed by Coulomb friction (at most the friction coefficient times the
normal impulse, never reversed; kept unchanged at zero friction), so a
collision never adds energy. A ball pressed against a wall by the tilt meets
it at every sub-step, so the friction of the impulses adds up to the sliding
friction of the pressing force.
"""
from __future__ import annotations

import numpy as np

from common import segments
from common.layout import Layout


class CollisionGrid:
    """Broad-phase tables for one layout.

    Candidate lists are padded with a far-away wall and hole (coordinates
    ``FAR``) that no ball can touch.

    ``candidates`` lists, per cell, the walls a ball in the cell can touch
    within one physics sub-step; ``step_walls`` and ``step_holes`` those it
    can reach within one control step of travel up to ``step_reach``.
    """

    FAR = 1e3

    def __init__(self, layout: Layout, *, cell: float = 0.0025, substep_reach: float = 0.005, step_reach: float = 0.012):
        self.layout = layout
        self.cell = cell
        self.step_reach = step_reach
        self.half_extent = layout.half_extent
        self.shape = (int(np.ceil(layout.width / cell)), int(np.ceil(layout.height / cell)))
        self._last_cell = np.array(self.shape) - 1
        gx = -self.half_extent[0] + (np.arange(self.shape[0]) + 0.5) * cell
        gy = -self.half_extent[1] + (np.arange(self.shape[1]) + 0.5) * cell
        centres = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
        half_diag = cell * np.sqrt(0.5)
        r = layout.ball_radius
        walls = layout.wall_boxes
        # One far-away degenerate wall (and hole) pads the candidate lists.
        padded = np.concatenate([walls, np.full((1, 4), self.FAR)], axis=0)
        self.wall_lo, self.wall_hi = padded[:, :2], padded[:, 2:]
        self.holes = np.concatenate([layout.holes.reshape(-1, 2), np.full((1, 2), self.FAR)], axis=0)
        border = np.min(self.half_extent - np.abs(centres), axis=1) - r
        wall_gap = segments.point_box_distance(centres, walls) - r if len(walls) else np.full((len(centres), 0), np.inf)
        hole_gap = (
            np.linalg.norm(centres[:, None] - layout.holes[None], axis=2) - layout.hole_radius
            if len(layout.holes)
            else np.full((len(centres), 0), np.inf)
        )
        self.candidates = self._table(wall_gap, half_diag + substep_reach)
        self.step_walls = self._table(wall_gap, half_diag + step_reach)
        self.step_holes = self._table(hole_gap, half_diag + step_reach)
        self.wall_clearance = (np.minimum(wall_gap.min(axis=1, initial=np.inf), border) - half_diag).reshape(self.shape)
        """Lower bound, over the cell, of the gap between ball surface and the nearest wall or border."""
        self.hole_clearance = (hole_gap.min(axis=1, initial=np.inf) - half_diag).reshape(self.shape)
        """Lower bound, over the cell, of how far the ball centre is from falling into a hole."""

    def _table(self, gap: np.ndarray, reach: float) -> np.ndarray:
        """Per cell, indices of the items with ``gap < reach``, padded with the far item."""
        near = gap < reach
        k = max(1, int(near.sum(axis=1).max(initial=0)))
        order = np.argsort(np.where(near, gap, np.inf), axis=1)[:, :k]
        pad = gap.shape[1]
        if order.shape[1] < k:
            order = np.full((len(gap), k), pad)
        table = np.where(np.take_along_axis(near, order, axis=1), order, pad) if gap.shape[1] else order
        return table.reshape(self.shape + (k,))

    def cells(self, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grid indices of (n, 2) positions, clipped to the board."""
        ij = ((pos + self.half_extent) * (1.0 / self.cell)).astype(np.intp)
        np.minimum(np.maximum(ij, 0, out=ij), self._last_cell, out=ij)
        return ij[:, 0], ij[:, 1]


def resolve_contacts(pos: np.ndarray, vel: np.ndarray, lo: np.ndarray, hi: np.ndarray, reach: float, limit: np.ndarray, restitution: float, iterations: int = 2, *, friction: float = 0.0) -> bool:
    """Push balls out of walls and the border, in place; True if any contact.

    ``lo``/``hi`` are the (n, k, 2) corners of each ball's candidate wall
    boxes; ``reach`` is the ball radius; ``limit`` the
    largest |x|, |y| of a ball centre. Each pass resolves the deepest wall
    contact of every ball; a ball touching two walls (a corner) is resolved
    again in the next pass. ``friction`` is the Coulomb coefficient of the
    tangential impulse.
    """
    touched = False
    active = None  # every ball, in the first pass
    reach2 = reach * reach
    for _ in range(iterations):
        if active is None:
            p, box_lo, box_hi = pos[:, None], lo, hi
        else:
            p, box_lo, box_hi = pos[active, None], lo[active], hi[active]
        diff = p - np.minimum(np.maximum(p, box_lo), box_hi)
        dist2 = (diff * diff).sum(axis=2)
        touching = (dist2 < reach2).sum(axis=1)  # walls each ball touches
        hit = np.flatnonzero(touching)
        if len(hit) == 0:
            break
        touched = True
        deepest = dist2[hit].argmin(axis=1)
        d = np.sqrt(dist2[hit, deepest])
        n = diff[hit, deepest] / np.maximum(d, 1e-12)[:, None]
        idx = hit if active is None else active[hit]
        pos[idx] += n * (reach - d)[:, None]
        v = vel[idx]
        vn = (v * n).sum(axis=1)
        impulse = (1 + restitution) * np.minimum(vn, 0.0)  # <= 0: into the wall
        if friction > 0.0:
            tangent = v - vn[:, None] * n  # the normal impulse leaves it as it is
            speed = np.sqrt((tangent * tangent).sum(axis=1))
            cut = np.minimum(speed, -friction * impulse) / np.maximum(speed, 1e-12)
            vel[idx] = v - impulse[:, None] * n - cut[:, None] * tangent
        else:
            vel[idx] = v - impulse[:, None] * n
        # Only a ball that touched two walls at once needs another pass.
        corner = touching[hit] > 1
        if not corner.any():
            break
        active = idx[corner]
    over = np.abs(pos) > limit
    if over.any():
        touched = True
        np.minimum(np.maximum(pos, -limit, out=pos), limit, out=pos)
        outward = over & (vel * np.sign(pos) > 0)
        if friction > 0.0:
            # The border's normal impulse on one axis brakes the other axis's velocity.
            brake = friction * (1 + restitution) * np.where(outward, np.abs(vel), 0.0)[:, ::-1]
            vel[:] = np.where(outward, vel, np.sign(vel) * np.maximum(np.abs(vel) - brake, 0.0))
        vel[outward] *= -restitution
    return touched


def in_hole(holes: np.ndarray, radius: float, pos: np.ndarray) -> np.ndarray:
    """Whether each ball centre lies within ``radius`` of one of its (n, k, 2) candidate holes."""
    diff = pos[:, None] - holes
    return (diff * diff).sum(axis=2).min(axis=1) < radius * radius
