"""The ``path`` and ``relative`` input sets for one control step in compiled C, equal to :meth:`Features.one` bit for bit.

:meth:`common.features.Features.one` computes the network's inputs on plain
Python floats in about 15 us; in the rig's paced loop, under the other
processes' work at the frame's time, it took 40 us (p99 80), a third of the
control step. This module computes the same numbers in one ctypes call: the
same float64 operations in the same order (no fused multiply-adds), then
float32. On the development machine it equalled ``Features.one`` bit for
bit; the tests hold it within 1e-6 m on every board, at every waypoint. Without a C compiler it is unavailable and the actor keeps
``Features.one``. The kernel always writes the whole estimate first; a board-free set's row is the same buffer
from its third entry on (x, y left out).
"""
from __future__ import annotations

import ctypes
import functools
import logging
from typing import Callable

import numpy as np

from common import features as F
from common.native import c_function

SOURCE = r"""
#include <math.h>

static double clamp(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

static double floor_div(double v, double w) {  /* Python's float v // w, which is not always floor(v / w) */
    double mod = fmod(v, w), div = (v - mod) / w, f;
    if (mod != 0.0 && ((w < 0) != (mod < 0))) div -= 1.0;
    if (div == 0.0) return copysign(0.0, v / w);
    f = floor(div);
    return div - f > 0.5 ? f + 1.0 : f;
}

/* seg: n_seg rows of (ax, ay, dx, dy, length_sq, start, length); arcs: n_seg + 1 cumulative arc lengths.
   cells: the grid's holes (x, y), cell_start[c] .. cell_start[c + 1] for cell c = i * grid_j + j;
   holes: every hole, for a point off the grid. out: 6 + 2 * n_ahead + 2 * n_nearest floats. */
void path_inputs(const float *state, int waypoint, const double *seg, int n_seg, const double *arcs,
                 const double *ahead, int n_ahead, const double *cells, const int *cell_start, int grid_i, int grid_j,
                 double origin_x, double origin_y, double cell_m, const double *holes, int n_holes, int n_nearest,
                 int behind, int after, float *out) {
    const double x = state[0], y = state[1];
    int first = 0, end = n_seg;
    if (waypoint >= 0) {
        first = waypoint - behind; if (first < 0) first = 0; if (first > n_seg - 1) first = n_seg - 1;
        end = waypoint + after; if (end > n_seg) end = n_seg;
    }
    double best_d2 = INFINITY, s0 = 0.0;
    for (int k = first; k < end; ++k) {
        const double *r = seg + 7 * k;
        double t = clamp(((x - r[0]) * r[2] + (y - r[1]) * r[3]) / r[4], 0.0, 1.0);
        double ox = x - r[0] - t * r[2], oy = y - r[1] - t * r[3];
        double d2 = ox * ox + oy * oy;
        if (d2 < best_d2) { best_d2 = d2; s0 = r[5] + t * r[6]; }
    }
    for (int j = 0; j < 6; ++j) out[j] = state[j];
    int o = 6;
    for (int a = 0; a < n_ahead; ++a) {
        double arc = clamp(s0 + ahead[a], 0.0, arcs[n_seg]);
        int lo = 0, hi = n_seg + 1;               /* bisect_right(arcs, arc) */
        while (lo < hi) { int mid = (lo + hi) / 2; if (arc < arcs[mid]) hi = mid; else lo = mid + 1; }
        int i = lo - 1; if (i < 0) i = 0; if (i > n_seg - 1) i = n_seg - 1;
        const double *r = seg + 7 * i;
        double t = (arc - r[5]) / sqrt(r[4]); if (t > 1.0) t = 1.0;
        out[o++] = (float)(r[0] + t * r[2] - x);
        out[o++] = (float)(r[1] + t * r[3] - y);
    }
    const double *cand = holes; int n_cand = n_holes;
    int ci = (int)floor_div(x - origin_x, cell_m), cj = (int)floor_div(y - origin_y, cell_m);
    if (0 <= ci && ci < grid_i && 0 <= cj && cj < grid_j) {
        int c = ci * grid_j + cj;
        cand = cells + 2 * cell_start[c]; n_cand = cell_start[c + 1] - cell_start[c];
    }
    double kd[8], kx[8], ky[8]; int kept = 0;      /* the n_nearest smallest (d2, dx, dy), in order */
    for (int h = 0; h < n_cand; ++h) {
        double dx = cand[2 * h] - x, dy = cand[2 * h + 1] - y, d2 = dx * dx + dy * dy;
        int p = kept;
        while (p > 0 && (d2 < kd[p - 1] || (d2 == kd[p - 1] && (dx < kx[p - 1] || (dx == kx[p - 1] && dy < ky[p - 1]))))) --p;
        if (p >= n_nearest) continue;
        for (int q = (kept < n_nearest ? kept : n_nearest - 1); q > p; --q) { kd[q] = kd[q - 1]; kx[q] = kx[q - 1]; ky[q] = ky[q - 1]; }
        kd[p] = d2; kx[p] = dx; ky[p] = dy;
        if (kept < n_nearest) ++kept;
    }
    for (int h = 0; h < kept; ++h) { out[o++] = (float)kx[h]; out[o++] = (float)ky[h]; }
}
"""

FLAGS = ("-O2", "-ffp-contract=off", "-std=gnu99")
"""No fused multiply-adds: each operation rounds as Python's floats do."""

log = logging.getLogger(__name__)


class Unavailable(RuntimeError):
    """No C compiler here, or compiling failed: the caller keeps ``Features.one``."""


@functools.cache
def _kernel():
    p, i, d = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
    return c_function(SOURCE, "path_inputs", stem="features", flags=FLAGS,
                      argtypes=[p, i, p, i, p, p, i, p, p, i, i, d, d, d, p, i, i, i, i, p], restype=None,
                      fallback="the actor computes the path inputs in Python", logger=log)


def compiled_inputs(features: F.Features) -> Callable[[np.ndarray, int], np.ndarray]:
    """``features.one``, compiled for the ``path`` and ``relative`` input sets where a C compiler is found (else itself)."""
    if features.name not in COMPILED:
        return features.one
    try:
        return CompiledPathInputs(features)
    except Unavailable:
        return features.one


COMPILED = (F.PATH, F.RELATIVE)
"""The input sets the kernel computes."""


class CompiledPathInputs:
    """``features.one`` for the ``path`` or ``relative`` input set, in one C call into preallocated buffers."""

    def __init__(self, features: F.Features):
        kernel = _kernel()
        if kernel is None:
            raise Unavailable("the compiled path inputs need a C compiler (set $CC)")
        if features.name not in COMPILED or F.NEAREST_HOLES > 8:
            raise ValueError(f"features: only the {list(COMPILED)} input sets with up to 8 holes are compiled")
        g = features.geometry
        self._seg = np.ascontiguousarray(g._segment_rows, np.float64)
        self._arcs = np.ascontiguousarray(g._arc_list, np.float64)
        self._ahead = np.asarray(features.ahead, np.float64)
        grid = features._grid
        cells = [hole for column in grid for cell in column for hole in cell]
        self._cells = np.ascontiguousarray(cells or [(0.0, 0.0)], np.float64)
        self._cell_start = np.cumsum([0] + [len(cell) for column in grid for cell in column]).astype(np.int32)
        self._holes = np.ascontiguousarray(features._holes, np.float64)
        self.state = np.empty(F.STATE_DIM, np.float32)
        self.out = np.empty(features.dim + features.first, np.float32)
        self._first = features.first
        origin = features._grid_origin
        self._kernel = kernel
        self._head = (self.state.ctypes.data,)
        self._tail = (self._seg.ctypes.data, len(self._seg), self._arcs.ctypes.data, self._ahead.ctypes.data,
                      len(self._ahead), self._cells.ctypes.data, self._cell_start.ctypes.data, len(grid),
                      len(grid[0]) if grid else 0, float(origin[0]), float(origin[1]), F.GRID_M,
                      self._holes.ctypes.data, len(self._holes), F.NEAREST_HOLES, F.BEHIND, F.AHEAD,
                      self.out.ctypes.data)

    def __call__(self, state: np.ndarray, waypoint: int) -> np.ndarray:
        self.state[:] = state
        self._kernel(*self._head, int(waypoint), *self._tail)
        return self.out[self._first :].copy()
