"""What does a Ray actor call cost its worker? A probe that uses Ray alone, no project code.

Each worker is a plain synchronous actor whose one method spins the CPU for ``MS`` milliseconds (as an expert's
solve does) and adds up the seconds it spent inside the method. The driver keeps ``K`` calls in flight per worker,
one state each, as the labeller pool's dispatcher does. Printed: each setting's share of the workers' time spent
inside calls; the rest is what every call costs around the work (Ray's receipt, argument and result handling, the
driver's own loop on the same cores), whatever the call carries. Run it on a quiet machine:

    python tools/probe_ray_calls.py [SECONDS]

On 2026-12-24 (ray 2.61, this project's 2-core machine, shared with another job: load 3-6) 15 ms calls spent
0.84-0.87 of the workers' time inside the call and 5 ms calls 0.66-0.76, with one, two or three in flight alike:
some 1.5-2.9 ms a call that pipelining does not hide. The reason the default fleet gives each labeller two more
rigs than its calls in flight, whose states go together in its next call (deploy.online_run.default_fleet;
docs/results.md).
"""
from __future__ import annotations

import json
import os
import sys
import threading
import time

import ray

SECONDS = float(sys.argv[1]) if len(sys.argv) > 1 else 6.0


@ray.remote
class Spinner:
    def __init__(self):
        self.inside_s = 0.0
        self.first: float | None = None

    def work(self, payload: bytes, ms: float) -> bytes:
        t0 = time.perf_counter()
        self.first = self.first or t0
        end = t0 + ms / 1e3
        while time.perf_counter() < end:
            pass
        self.inside_s += time.perf_counter() - t0
        return payload

    def share_inside(self) -> tuple[float, float]:
        return self.inside_s, time.perf_counter() - self.first


def measure(workers: int, in_flight: int, ms: float) -> dict:
    actors = [Spinner.remote() for _ in range(workers)]
    ray.get([a.__ray_ready__.remote() for a in actors])
    calls = [0] * workers
    end = time.monotonic() + SECONDS

    def drive(i: int) -> None:  # one driver thread a worker: its calls are waited for in order
        pending = [actors[i].work.remote(b"x" * 300, ms) for _ in range(in_flight)]
        while time.monotonic() < end:
            ray.get(pending.pop(0))
            calls[i] += 1
            pending.append(actors[i].work.remote(b"x" * 300, ms))
        ray.get(pending)

    threads = [threading.Thread(target=drive, args=(i,)) for i in range(workers)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    shares = ray.get([a.share_inside.remote() for a in actors])
    for a in actors:
        ray.kill(a)
    inside = sum(s for s, _ in shares) / sum(w for _, w in shares)
    return {"workers": workers, "in_flight": in_flight, "ms": ms, "inside_calls": round(inside, 3),
            "calls": sum(calls), "cost_per_call_ms": round(ms * (1 / inside - 1), 2)}


def main() -> None:
    os.environ.setdefault("RAY_AUTH_MODE", "disabled")
    ray.init(num_cpus=4, include_dashboard=False, logging_level="ERROR")
    try:
        for ms in (15.0, 5.0):
            for workers in (1, 2):
                for in_flight in (1, 2, 3):
                    print(json.dumps(measure(workers, in_flight, ms)), flush=True)
    finally:
        ray.shutdown()


if __name__ == "__main__":
    main()
