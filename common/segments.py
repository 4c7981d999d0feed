"""Vectorised distances between points, line segments and boxes (numpy).

Segments are rows ``[x0, y0, x1, y1]``; axis-aligned boxes are rows
``[x_lo, y_lo, x_hi, y_hi]``. Every function broadcasts points (or segments)
against segments (or boxes) and returns an array of shape (n, m).
"""
from __future__ import annotations

import numpy as np


def closest_points(points: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """(n, m, 2) closest point on each segment to each point."""
    a = segs[None, :, :2]
    ab = segs[None, :, 2:] - a
    ap = points[:, None, :] - a
    denom = np.maximum(np.einsum("nmk,nmk->nm", ab, ab), 1e-18)
    t = np.clip(np.einsum("nmk,nmk->nm", ap, ab) / denom, 0.0, 1.0)
    return a + t[..., None] * ab


def point_distance(points: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """(n, m) Euclidean distance from each point to each segment."""
    points = np.atleast_2d(points)
    return np.linalg.norm(points[:, None, :] - closest_points(points, segs), axis=-1)


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (b[..., 0] - o[..., 0])


def intersects(s1: np.ndarray, s2: np.ndarray) -> np.ndarray:
    """(n, m) whether segment i of ``s1`` properly crosses segment j of ``s2``."""
    p, q = s1[:, None, :2], s1[:, None, 2:]
    r, s = s2[None, :, :2], s2[None, :, 2:]
    d1 = _cross(r, s, p)
    d2 = _cross(r, s, q)
    d3 = _cross(p, q, r)
    d4 = _cross(p, q, s)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


def segment_distance(s1: np.ndarray, s2: np.ndarray) -> np.ndarray:
    """(n, m) minimum distance between segments (0 where they cross)."""
    s1 = np.atleast_2d(s1)
    s2 = np.atleast_2d(s2)
    d = np.minimum(
        np.minimum(point_distance(s1[:, :2], s2), point_distance(s1[:, 2:], s2)),
        np.minimum(point_distance(s2[:, :2], s1).T, point_distance(s2[:, 2:], s1).T),
    )
    return np.where(intersects(s1, s2), 0.0, d)


def hits_boxes(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Whether segment ``a[i] -> b[i]`` meets the axis-aligned box ``[lo, hi]``.

    ``a``, ``b`` are (n, 2); ``lo``, ``hi`` broadcast against (n, m, 2) (one
    set of boxes for all segments, or one per segment). Returns (n, m). The
    slab method: the segment's parameter interval inside every slab must
    overlap [0, 1]; a zero-length axis needs its coordinate inside the slab.
    """
    start = a[:, None, :]
    d = (b - a)[:, None, :]
    flat = np.abs(d) < 1e-15
    inv = 1.0 / np.where(flat, 1.0, d)
    t0 = (lo - start) * inv
    t1 = (hi - start) * inv
    inside = (start >= lo) & (start <= hi)
    t_near = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(t0, t1)).max(axis=2)
    t_far = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(t0, t1)).min(axis=2)
    return (t_near <= t_far) & (t_far >= 0.0) & (t_near <= 1.0)


def point_box_distance(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(n, m) distance from each point to each axis-aligned box (0 inside)."""
    p = np.atleast_2d(points)[:, None, :]
    lo, hi = boxes[None, :, :2], boxes[None, :, 2:]
    gap = np.maximum(np.maximum(lo - p, p - hi), 0.0)
    return np.sqrt((gap * gap).sum(axis=2))
