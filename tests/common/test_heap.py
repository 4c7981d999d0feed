import ctypes
import sys

import pytest

from common.heap import release_free_memory


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 1e6


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc_trim")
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
