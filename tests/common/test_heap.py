import ctypes
import os
import sys

import pytest

from common.heap import release_free_memory


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


GLIBC = sys.platform.startswith("linux") and "CS_GNU_LIBC_VERSION" in getattr(os, "confstr_names", {})


@pytest.mark.skipif(not GLIBC, reason="glibc's malloc_trim")
def test_free_heap_pages_go_back_to_the_system():
    """Freed memory below a live allocation stays resident until it is released."""
    libc = ctypes.CDLL(None)
    libc.malloc.restype = ctypes.c_void_p
    libc.free.argtypes = [ctypes.c_void_p]
    blocks = [libc.malloc(1000) for _ in range(100_000)]  # 100 MB in the heap, below the mmap threshold
    for b in blocks:
        ctypes.memset(b, 1, 1000)
    pin = libc.malloc(1000)  # above them: the heap cannot shrink past it
    for b in blocks:
        libc.free(b)
    try:
        held = _rss_mb()
        assert release_free_memory()
        assert _rss_mb() < held - 50
    finally:
        libc.free(pin)
