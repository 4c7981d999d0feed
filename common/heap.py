"""Hand the heap's free pages back to the system, where the C library allows it.

glibc's malloc keeps what a process frees in its arenas (one per thread that
allocates: Zenoh's runtime threads, numpy, msgpack) and reuses it, so a
role's resident memory stays at its high-water mark and creeps as the
arenas fragment. In a rig actor about 20 MB of each half minute's churn
(state batches, labels, a new network's 4 MB arrays) sat free in the arenas;
``malloc_trim`` returns those pages, so the resident set a supervisor samples
is what the role holds. It takes 1 to 8 ms and holds the arenas' locks
meanwhile, so a real-time role calls it between episodes, never in a control
step. Elsewhere than glibc (macOS, musl) it does nothing.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import functools


@functools.cache
def _malloc_trim():
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        return ctypes.CDLL(name).malloc_trim
    except (OSError, AttributeError):  # not glibc
        return None


def release_free_memory() -> bool:
    """Return the heap's free pages to the system (glibc's ``malloc_trim(0)``); False where there is none."""
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True
