"""Dispatching state batches over a pool of labelling workers, sticky by episode, nothing lost.

The dispatcher knows workers only through a :class:`Backend` (a Ray pool in
deployment, an in-process worker in tests)::

    dispatcher = Dispatcher(backend, max_in_flight=2)
    dispatcher.add(batch, payload)           # any thread
    for job, payload in dispatcher.pump(0.05):   # the service's loop: submit what fits, collect what is done
        publish(payload)

* **Sticky**: every batch of one episode goes to the worker that labelled the
  episode's first batch, so that each state warm-starts from the previous
  one's solution. A new episode goes to the worker with the fewest episodes
  stuck to it, then the least loaded: on the expert's turns each rig waits
  for one label at a time, so the rigs spread evenly keep every worker busy,
  where the load of the moment (nothing, for a worker whose rigs are between
  two states) piled rigs on some workers while others idled.
* **Bounded**: at most ``max_in_flight`` calls per worker; the rest waits in
  the worker's queue. Urgent batches (the actor waits on them to drive) jump
  to the front of their queue.
* **Coalesced when behind**: with a backend that takes several batches in one
  call (``submit_many``), the batches waiting for a worker beyond its free
  calls go together, up to ``coalesce_states`` states a call, so that a pool
  of many small calls (a fleet's single urgent states) pays a call's overhead
  (Ray's, on a loaded host several times the expert's own time) once for
  several; with nothing waiting beyond the free calls, each batch goes alone.
* **Nothing lost**: a call whose worker died is submitted again, at the front
  of that worker's queue (the pool restarts the worker), after
  ``retry_backoff_s`` doubled per loss in a row (0: at once), so that a
  worker that is restarting is not given up in the time it takes to restart;
  a worker that keeps failing is given up and its queue moves to the others.
  A job's result is returned once: a call of a given-up worker that still
  comes back is dropped, since its job was handed to another worker.
"""
from __future__ import annotations

import itertools
import logging
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Callable, Hashable, Protocol

from common.wire.messages import StateBatch

log = logging.getLogger(__name__)


class WorkerLost(Exception):
    """A call that ended because its worker died or became unreachable."""


class Backend(Protocol):
    """A pool of labelling workers that take and return wire payloads."""

    def workers(self) -> list[str]:
        """Names of the pool's workers."""

    def submit(self, worker: str, payload: bytes) -> Hashable:
        """Start labelling ``payload`` on ``worker``; a handle for :meth:`wait`."""

    def wait(self, handles: list[Hashable], timeout: float) -> list[tuple[Hashable, bytes | list[bytes] | WorkerLost]]:
        """The calls among ``handles`` that finished within ``timeout`` seconds, with their results (a list of
        payloads for a call of ``submit_many``)."""

    # Optional: ``submit_many(worker, payloads) -> handle``, several batches labelled in one call, in order.


@dataclass
class Job:
    """One state batch on its way through the pool."""

    id: int
    batch: StateBatch
    payload: bytes
    worker: str = ""
    attempts: int = 0
    queued_at: float = field(default_factory=time.monotonic)


@dataclass
class _Worker:
    name: str
    queue: deque = field(default_factory=deque)
    in_flight: dict = field(default_factory=dict)
    losses: int = 0
    dead: bool = False
    resume_at: float = 0.0
    """No calls are submitted to it before this time (after a loss, with a backoff)."""
    occupied_s: float = 0.0
    """Seconds it had at least one call in flight (closed spans)."""
    occupied_since: float | None = None
    """When its current span of calls in flight began (None: nothing in flight)."""

    def occupy(self, now: float) -> None:
        if self.occupied_since is None:
            self.occupied_since = now

    def release(self, now: float) -> None:
        """Close the span of calls in flight if none is left."""
        if not self.in_flight and self.occupied_since is not None:
            self.occupied_s += now - self.occupied_since
            self.occupied_since = None


class NoWorkersError(RuntimeError):
    """Every worker of the pool was given up."""


class Dispatcher:
    """Sticky, bounded, loss-free dispatch of state batches (see the module docstring)."""

    def __init__(self, backend: Backend, *, max_in_flight: int = 2, give_up_after: int = 5,
                 retry_backoff_s: float = 0.0, clock: Callable[[], float] = time.monotonic, coalesce_states: int = 16):
        if max_in_flight < 1:
            raise ValueError("dispatcher: max_in_flight must be at least 1")
        self.backend = backend
        self.max_in_flight = max_in_flight
        self.coalesce_states = coalesce_states if hasattr(backend, "submit_many") else 1
        """States one call may carry when batches wait beyond a worker's free calls (1: a batch a call)."""
        self.give_up_after = give_up_after
        self.retry_backoff_s = retry_backoff_s
        self.clock = clock
        self.workers = {name: _Worker(name) for name in backend.workers()}
        if not self.workers:
            raise NoWorkersError("dispatcher: the pool has no workers")
        self._sticky: dict[tuple[str, int], str] = {}
        self._episode_of_rig: dict[str, int] = {}
        self._ids = itertools.count()
        self._lock = threading.Lock()
        self.resubmitted = 0
        """Calls submitted again after their worker died."""

    # -- input (any thread) -------------------------------------------------
    def add(self, batch: StateBatch, payload: bytes) -> Job:
        with self._lock:
            job = Job(next(self._ids), batch, payload)
            worker = self._route(batch)
            job.worker = worker.name
            if batch.urgent:
                worker.queue.appendleft(job)
            else:
                worker.queue.append(job)
            return job

    def _route(self, batch: StateBatch) -> _Worker:
        key = (batch.rig, batch.episode)
        name = self._sticky.get(key)
        if name is None or self.workers[name].dead:
            previous = self._episode_of_rig.get(batch.rig)
            if previous is not None and previous != batch.episode:
                self._sticky.pop((batch.rig, previous), None)  # that episode is over
            live = [w for w in self.workers.values() if not w.dead]
            if not live:
                raise NoWorkersError("dispatcher: every worker was given up; restart the labeller service")
            episodes = Counter(self._sticky.values())
            name = min(live, key=lambda w: (episodes[w.name], len(w.queue) + len(w.in_flight), w.name)).name
            self._sticky[key] = name
            self._episode_of_rig[batch.rig] = batch.episode
        return self.workers[name]

    # -- the service's loop ---------------------------------------------------
    def pump(self, timeout: float) -> list[tuple[Job, bytes]]:
        """Submit what fits, then wait up to ``timeout`` for finished calls; the finished jobs."""
        self._submit()
        handles = [h for w in self.workers.values() for h in w.in_flight]
        if not handles:
            time.sleep(min(timeout, 0.005))
            return []
        done = []
        for handle, result in self.backend.wait(handles, timeout):
            with self._lock:
                owner = self._owner(handle)
                if owner is None:  # a call of a worker given up meanwhile: its jobs went to another worker
                    log.info("labeller: dropped a late result of a given-up worker (its job was handed on)")
                    continue
                worker, jobs = owner
                worker.release(self.clock())
                if isinstance(result, WorkerLost):
                    self._lost(worker, jobs, result)
                else:
                    worker.losses = 0
                    results = result if isinstance(result, list) else [result]
                    done.extend(zip(jobs, results))
        self._submit()
        return done

    def _owner(self, handle) -> tuple[_Worker, list[Job]] | None:
        for worker in self.workers.values():
            if handle in worker.in_flight:
                return worker, worker.in_flight.pop(handle)
        return None

    def _lost(self, worker: _Worker, jobs: list[Job], error: WorkerLost) -> None:
        """One call lost (of one batch, or of several coalesced): its batches go back to the front, in order.

        The calls a worker held when it died fail together: one lost while the worker is still backing off from
        a loss is the same death, not one more in a row (counted so, two calls in flight gave a worker that Ray
        took 40 s to restart on a loaded machine up after 8 s instead of the 31.5 s of backoffs meant)."""
        self.resubmitted += len(jobs)
        now = self.clock()
        same_death = self.retry_backoff_s > 0 and worker.losses > 0 and now < worker.resume_at
        if not same_death:
            worker.losses += 1
            if self.retry_backoff_s > 0:
                worker.resume_at = now + self.retry_backoff_s * 2 ** (worker.losses - 1)
        log.warning("labeller worker %s lost a call (%s); submitting %s again", worker.name, error,
                    ", ".join(f"batch {job.batch.rig}/{job.batch.seq}" for job in jobs))
        worker.queue.extendleft(reversed(jobs))
        if not same_death and worker.losses >= self.give_up_after:
            worker.dead = True
            log.error("labeller worker %s failed %d calls in a row; giving it up and moving its queue",
                      worker.name, worker.losses)
            orphans = list(worker.queue) + [job for jobs in worker.in_flight.values() for job in jobs]
            worker.queue.clear()
            worker.in_flight.clear()
            worker.release(now)
            for key, name in list(self._sticky.items()):
                if name == worker.name:
                    del self._sticky[key]
            for orphan in orphans:
                target = self._route(orphan.batch)
                orphan.worker = target.name
                target.queue.append(orphan)

    def _submit(self) -> None:
        with self._lock:
            now = self.clock()
            for worker in self.workers.values():
                if worker.resume_at > now:
                    continue
                while not worker.dead and worker.queue and len(worker.in_flight) < self.max_in_flight:
                    jobs = [worker.queue.popleft()]
                    free = self.max_in_flight - len(worker.in_flight)  # calls this one is among
                    states = len(jobs[0].batch.states)
                    while worker.queue and len(worker.queue) >= free \
                            and states + len(worker.queue[0].batch.states) <= self.coalesce_states:
                        states += len(worker.queue[0].batch.states)
                        jobs.append(worker.queue.popleft())
                    for job in jobs:
                        job.attempts += 1
                    if len(jobs) == 1:
                        handle = self.backend.submit(worker.name, jobs[0].payload)
                    else:
                        handle = self.backend.submit_many(worker.name, [job.payload for job in jobs])
                    worker.in_flight[handle] = jobs
                    worker.occupy(now)

    # -- figures ------------------------------------------------------------
    @property
    def queued(self) -> int:
        with self._lock:
            return sum(len(w.queue) for w in self.workers.values())

    @property
    def in_flight(self) -> int:
        with self._lock:
            return sum(len(w.in_flight) for w in self.workers.values())

    @property
    def pending_states(self) -> int:
        """States queued or in flight."""
        with self._lock:
            return sum(len(j.batch.states) for w in self.workers.values()
                       for j in (*w.queue, *(job for jobs in w.in_flight.values() for job in jobs)))

    @property
    def occupied_s(self) -> float:
        """Seconds the workers had at least one call in flight, summed over workers: over the pool's active
        seconds and its workers, the share of the time it was given work (the rest, it waited for states); the
        solves' own share (``labeler/busy_s``) is lower by each call's cost around its solves (Ray's round trip,
        decoding, the expert's Python)."""
        now = self.clock()
        with self._lock:
            return sum(w.occupied_s + (now - w.occupied_since if w.occupied_since is not None else 0.0)
                       for w in self.workers.values())

    @property
    def live_workers(self) -> int:
        return sum(not w.dead for w in self.workers.values())


class LocalBackend:
    """Workers in this process, called one at a time from :meth:`wait` (tests, a pool-less service)."""

    def __init__(self, workers: dict):
        self._workers = workers
        self._calls: dict[int, tuple[str, bytes]] = {}
        self._ids = itertools.count()

    def workers(self) -> list[str]:
        return list(self._workers)

    def stats(self) -> dict[str, dict]:
        """Each worker's own figures (``LabelWorker.stats``), as the Ray pool's."""
        return {name: w.stats() for name, w in self._workers.items() if hasattr(w, "stats")}

    def submit(self, worker: str, payload: bytes) -> int:
        handle = next(self._ids)
        self._calls[handle] = (worker, payload)
        return handle

    def wait(self, handles, timeout):
        """Runs the oldest of ``handles`` (one call per wait, like a pool where one finished)."""
        for handle in sorted(handles):
            if handle in self._calls:
                worker, payload = self._calls.pop(handle)
                try:
                    return [(handle, self._workers[worker].label_payload(payload))]
                except Exception as exc:  # noqa: BLE001 - reported as a lost call, like a crashed worker
                    return [(handle, WorkerLost(f"{type(exc).__name__}: {exc}"))]
        return []
