"""Waiting for the camera's next frame without letting the core go cold.

A control step that follows 18 ms of sleep runs several times slower than
one that follows another. While a core sleeps, other work (another process,
another virtual machine on the host) takes its caches, its translation
buffers and its branch predictors, and a virtual core that halts is handed
back to the host. On the 2-core development VM, a no-op Python call took
5 us after an 18 ms sleep against 0.2 us back to back; the network's call
150 against 42 us.

So a real-time loop (:class:`~actors.ros.rig.RosRig` with ``warm_ms``)
sleeps only until shortly before the next frame is due, then, until the
frame arrives, rehearses its control step on the last state (the code, the
path inputs and the weights it is about to use) between short polls: the
frame's own step then runs as warm as one that follows another.

The poll is a small C loop called through ctypes, so it holds no GIL while
it waits and Zenoh's thread delivers the frame (and sets the counter the
loop reads) as it would while the actor slept; it yields the core at each
turn, for a thread that delivers the frame may be waiting for it. Without
a C compiler the poll sleeps in short naps instead, which lets the core go
idle between them.
"""
from __future__ import annotations

import ctypes
import functools
import logging
import platform
import time

import numpy as np

from common.native import c_function

SOURCE = r"""
#define _GNU_SOURCE
#include <sched.h>
#include <time.h>
#if defined(__x86_64__) || defined(__i386__)
#define RELAX() __builtin_ia32_pause()
#elif defined(__aarch64__) || defined(__arm__)
#define RELAX() __asm__ __volatile__("yield")
#else
#define RELAX() ((void)0)
#endif

static double seconds(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* Poll *counter until it differs from seen or timeout_s have passed; return the counter's last value. */
long long poll_counter(const long long *counter, long long seen, double timeout_s) {
    const double deadline = seconds() + timeout_s;
    for (;;) {
        long long now = __atomic_load_n(counter, __ATOMIC_ACQUIRE);
        if (now != seen || seconds() >= deadline) return now;
        for (int i = 0; i < 32; ++i) RELAX();
        sched_yield();
    }
}
"""

NAP_S = 20e-6
"""Without the C poll: the nap between two looks at the counter."""

log = logging.getLogger(__name__)


@functools.cache
def _poll():
    return c_function(SOURCE, "poll_counter", stem="frame_wait", flags=("-O2", "-std=gnu99"),
                      argtypes=[ctypes.c_void_p, ctypes.c_longlong, ctypes.c_double], restype=ctypes.c_longlong,
                      extra_key=platform.machine(), fallback="the rig naps between looks for each frame", logger=log)


class FrameCounter:
    """A counter that one thread sets (frames arrived) and another polls, holding no GIL while it polls."""

    def __init__(self, *, compiled: bool = True) -> None:
        self._value = np.zeros(1, np.int64)
        self._poll = _poll() if compiled else None

    @property
    def spins(self) -> bool:
        """Whether :meth:`poll` keeps the core busy (the C poll) rather than napping."""
        return self._poll is not None

    @property
    def value(self) -> int:
        return int(self._value[0])

    def set(self, value: int) -> None:
        self._value[0] = value

    def poll(self, seen: int, deadline: float) -> int:
        """Wait until the counter differs from ``seen`` or ``time.monotonic()`` reaches ``deadline``; its value."""
        if self._poll is not None:
            return int(self._poll(self._value.ctypes.data, seen, max(0.0, deadline - time.monotonic())))
        while (now := self.value) == seen and time.monotonic() < deadline:
            time.sleep(NAP_S)
        return now
