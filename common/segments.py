"""Vectorised tests between points, line segments and axis-aligned boxes (numpy).

Boxes are rows ``[x_lo, y_lo, x_hi, y_hi]`` (the layout's walls). Every
function broadcasts points (or segments) against boxes and returns an array of
shape (n, m).
"""
from __future__ import annotations

import numpy as np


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
