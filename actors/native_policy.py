"""The network in compiled C: one call per control, and only the weights of the units that fire are read.

A hidden layer's input is a ReLU's output, and in a trained policy most of
it is zero (41-44 % of the first layer's units fire at a time in the trained
``test`` and ``brio`` networks): the product ``W h`` needs only the columns of ``W`` whose ``h`` is
positive. numpy cannot skip them without copying them first (a gather costs
more than the 4 MB it saves), so this path computes the whole network in a
small C kernel, compiled once per machine by the system compiler
(:mod:`common.native`) and called through ctypes into preallocated buffers.
It computes the same float32 function as the numpy path, in another order of
summation (within float32 rounding of the trained torch model). Without a C compiler the
path is unavailable and the actor keeps numpy.
"""
from __future__ import annotations

import ctypes
import functools
import logging

import numpy as np

from actors.folded import folded_layers
from common.files.modelfile import PolicyWeights
from common.native import c_function

SOURCE = r"""
/* A ReLU network at batch size 1; each layer's weights transposed, (in, out) row-major. */
static void layer(int n_in, int n_out, const float *restrict h, const float *restrict wt,
                  const float *restrict b, float *restrict out, int relu_input) {
    int active[n_in], n = 0;  /* the units that fire (NaN counts as firing: it must reach the command) */
    for (int i = 0; i < n_in; ++i)
        if (relu_input ? !(h[i] <= 0.0f) : h[i] != 0.0f) active[n++] = i;
    for (int j = 0; j < n_out; ++j) out[j] = b[j];
    int k = 0;
    for (; k + 4 <= n; k += 4) {  /* four rows per pass: the output is loaded and stored a quarter as often */
        const float a0 = h[active[k]], a1 = h[active[k + 1]], a2 = h[active[k + 2]], a3 = h[active[k + 3]];
        const float *restrict r0 = wt + (long)active[k] * n_out, *restrict r1 = wt + (long)active[k + 1] * n_out;
        const float *restrict r2 = wt + (long)active[k + 2] * n_out, *restrict r3 = wt + (long)active[k + 3] * n_out;
        for (int j = 0; j < n_out; ++j) out[j] += a0 * r0[j] + a1 * r1[j] + a2 * r2[j] + a3 * r3[j];
    }
    for (; k < n; ++k) {
        const float a = h[active[k]];
        const float *restrict row = wt + (long)active[k] * n_out;
        for (int j = 0; j < n_out; ++j) out[j] += a * row[j];
    }
}

void mlp_forward(int n_layers, const int *dims, const float *const *wts, const float *const *bs,
                 const float *x, float *scratch_a, float *scratch_b, float *out) {
    const float *h = x;
    for (int k = 0; k < n_layers; ++k) {
        float *o = (k == n_layers - 1) ? out : ((k % 2) ? scratch_b : scratch_a);
        layer(dims[k], dims[k + 1], h, wts[k], bs[k], o, k > 0);
        if (k < n_layers - 1)
            for (int j = 0; j < dims[k + 1]; ++j) o[j] = o[j] < 0.0f ? 0.0f : o[j];  /* NaN stays NaN */
        h = o;
    }
}
"""

FLAGS = ("-O3", "-march=native", "-std=c99")

log = logging.getLogger(__name__)


class Unavailable(RuntimeError):
    """No C compiler here, or compiling failed: the caller keeps another path."""


@functools.cache
def _kernel():
    p = ctypes.c_void_p
    return c_function(SOURCE, "mlp_forward", stem="policy", flags=FLAGS, argtypes=[ctypes.c_int, p, p, p, p, p, p, p],
                      restype=None, fallback="the actor keeps the numpy path", logger=log)


class CPath:
    """The network in one C call per control, skipping the weights of units that do not fire.

    One instance per thread: its input, scratch and output buffers are its own, and the call releases the GIL.
    """

    name = "c"
    keeps_state = False

    def __init__(self, policy: PolicyWeights):

        kernel = _kernel()
        if kernel is None:
            raise Unavailable("the c inference path needs a C compiler (set $CC), and its compile failed or none was "
                              "found (see the log); use --inference numpy or auto")
        layers = folded_layers(policy)
        self._keep = [np.ascontiguousarray(w.T, np.float32) for w, _ in layers]  # (in, out)
        self._keep += [np.ascontiguousarray(b, np.float32) for _, b in layers]
        wts, bs = self._keep[: len(layers)], self._keep[len(layers):]
        self.dims = np.array([wts[0].shape[0], *(w.shape[1] for w in wts)], np.int32)
        self._wts = (ctypes.c_void_p * len(wts))(*(w.ctypes.data for w in wts))
        self._bs = (ctypes.c_void_p * len(bs))(*(b.ctypes.data for b in bs))
        widest = int(self.dims.max())
        self.x = np.empty(self.dims[0], np.float32)
        self.out = np.empty(self.dims[-1], np.float32)
        self._scratch = (np.empty(widest, np.float32), np.empty(widest, np.float32))
        self._kernel = kernel
        self._args = (len(wts), self.dims.ctypes.data, ctypes.addressof(self._wts), ctypes.addressof(self._bs),
                      self.x.ctypes.data, self._scratch[0].ctypes.data, self._scratch[1].ctypes.data,
                      self.out.ctypes.data)

    def __call__(self, state: np.ndarray) -> np.ndarray:
        self.x[:] = state
        self._kernel(*self._args)
        return self.out.copy()
