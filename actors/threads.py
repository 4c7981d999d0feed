"""Thread limits for batch-size-1 inference in the control loop.

At batch 1 a matrix-vector product is far too small to share between cores:
a multi-threaded BLAS spends more waking its threads than computing (a
numpy control measured 4 ms instead of 0.2 ms in the simulated loop). The
actor therefore runs BLAS single-threaded.
"""
from __future__ import annotations

import ctypes
import logging

log = logging.getLogger(__name__)

_SETTERS = (
    "scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
    "openblas_set_num_threads64_", "openblas_set_num_threads", "MKL_Set_Num_Threads",
)


def limit_blas_threads(threads: int = 1) -> list[str]:
    """Set the thread count of every BLAS loaded in this process; the libraries it changed."""
    changed = []
    for path in _loaded_blas():
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _SETTERS:
            setter = getattr(lib, name, None)
            if setter is not None:
                setter(ctypes.c_int(threads))
                changed.append(path)
                break
    if not changed:
        log.warning("no BLAS thread control found; set OPENBLAS_NUM_THREADS=1 (or MKL_NUM_THREADS=1) for the actor")
    return changed


def _loaded_blas() -> list[str]:
    try:
        with open("/proc/self/maps") as maps:
            paths = {line.split()[-1] for line in maps if ".so" in line}
    except OSError:
        return []
    return sorted(p for p in paths if "openblas" in p.lower() or "mkl_rt" in p.lower())
