"""Thread limits for batch-size-1 inference in the control loop.

At batch 1 a matrix-vector product is far too small to share between cores:
a multi-threaded BLAS spends more waking its threads than computing (a
numpy control measured 4 ms instead of 0.2 ms in the simulated loop). The
actor therefore runs BLAS single-threaded, through threadpoolctl.
"""
from __future__ import annotations

import logging

from threadpoolctl import threadpool_info, threadpool_limits

log = logging.getLogger(__name__)


def limit_blas_threads(threads: int = 1) -> list[str]:
    """Limit every BLAS loaded in this process to ``threads``; the libraries it changed."""
    threadpool_limits(limits=threads, user_api="blas")
    changed = [info["filepath"] for info in threadpool_info() if info.get("user_api") == "blas"]
    if not changed:
        log.warning("no BLAS thread control found; set OPENBLAS_NUM_THREADS=1 (or MKL_NUM_THREADS=1) for the actor")
    return changed
