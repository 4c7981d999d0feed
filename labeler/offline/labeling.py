"""Labelling a states file in chunks over a pool of workers, resumable, nothing labelled twice.

The loop knows the pool only as a :class:`labeler.dispatch.Backend` (Ray
actors in deployment, in-process workers in tests), and it uses the same
dispatcher and workers as the online labeller service::

    result = label_states(states, backend, Path("data/offline"), OfflineConfig(chunk=1000))

* **Chunks along the path.** The pending state ids are cut into chunks of
  consecutive ids (``chunk`` of them, aligned to multiples of ``chunk``),
  which lie along the path. Within a chunk the states go to the worker in
  nearest-neighbour order (:func:`neighbour_order`), so that each state
  warm-starts from a close neighbour's plan; each chunk is one episode of the
  expert, cold at its first state.
* **Written as they complete.** Every finished chunk becomes one frame of the
  dataset shards in ``out`` (:class:`common.files.dataset.ShardWriter`), with each
  row's state id. A frame is all or nothing (checksummed), so a chunk is
  either wholly in the shards or not at all.
* **Resumable.** A rerun reads the state ids already in ``out`` (cutting a
  torn last frame off first: a crash mid-write) and labels only the rest;
  ``out`` must hold labels of the same states file. At the end
  :func:`check` counts every state id across the shards: each exactly once.
* **Bounded.** Only a few chunks per worker are handed to the dispatcher at a
  time, so a worker that finishes early gets the next chunk (no fixed split).
"""
from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from common.files import dataset
from common import wire
from common.files.dataset import NO_POLICY, Samples, ShardWriter, episode_id
from common.wire.messages import LabelledBatch, StateBatch
from common.roles import LMPC, NONE
from common.files.statefile import StateFile
from labeler.dispatch import Backend, Dispatcher, NoWorkersError

log = logging.getLogger(__name__)

RIG = "offline"
"""The ``rig`` name of offline state batches."""
PREFIX = "labels"
"""Shard file prefix of an offline label directory."""


@dataclass(frozen=True)
class OfflineConfig:
    """How the states are cut into chunks and fed to the pool."""

    chunk: int = 1000
    """States per chunk (one call of a worker, one shard frame; at most 4096)."""
    order: str = "neighbours"
    """Order within a chunk: ``neighbours`` (a nearest-neighbour tour, for warm starts) or ``ids``."""
    order_scale: tuple[float, ...] = (0.002, 0.002, 0.016, 0.016, 0.0067, 0.0067)
    """Distance scales of x, y (m), vx, vy (m/s), alpha, beta (rad) for the tour (measured: position counts
    most for a warm start, then velocity, then tilt)."""
    max_in_flight: int = 2
    """Calls in flight per worker."""
    ahead: int = 2
    """Chunks queued per worker beyond those in flight."""
    give_up_after: int = 6
    """A worker that loses this many calls in a row is given up."""
    retry_backoff_s: float = 0.5
    """A worker's lost call is submitted again after this, doubled per loss in a row (with 6 losses:
    about 30 s to come back, as a restarting worker on a lost node needs)."""
    stall_s: float = 900.0
    """With calls in flight and no chunk back for this long, stop (the rerun continues): workers lost for good."""
    shard_samples: int = 65536
    """Samples per shard file."""

    def __post_init__(self) -> None:
        if not 1 <= self.chunk <= 4096:
            raise ValueError(f"offline: chunk must lie in 1..4096 states, got {self.chunk}")
        if self.order not in ("neighbours", "ids"):
            raise ValueError(f"offline: order must be neighbours or ids, got {self.order!r}")
        if len(self.order_scale) != 6 or min(self.order_scale) <= 0:
            raise ValueError("offline: order_scale needs six positive scales (x, y, vx, vy, alpha, beta)")
        for name in ("max_in_flight", "give_up_after", "shard_samples"):
            if getattr(self, name) < 1:
                raise ValueError(f"offline: {name} must be at least 1, got {getattr(self, name)}")
        if self.ahead < 0 or self.retry_backoff_s < 0:
            raise ValueError(f"offline: ahead and retry_backoff_s must be >= 0, got {self.ahead} and {self.retry_backoff_s}")
        if not self.stall_s > 0:
            raise ValueError(f"offline: stall_s must be positive, got {self.stall_s}")


@dataclass(frozen=True)
class Progress:
    """Where a labelling run stands (counts of states)."""

    total: int
    resumed: int
    """Already labelled when this run started."""
    done: int
    """Labelled by this run so far (any outcome)."""
    fallback: int
    """Of ``done``: labelled by the linear fallback."""
    failed: int
    """Of ``done``: no solver could label."""
    elapsed_s: float
    workers: int

    @property
    def labels_per_s(self) -> float:
        return self.done / self.elapsed_s if self.elapsed_s > 0 else 0.0


@dataclass(frozen=True)
class Check:
    """The final count of state ids across the shards."""

    states: int
    """States in the states file."""
    samples: int
    """Rows in the shards."""
    unique: int
    """Distinct state ids among them."""
    duplicates: int
    """Rows whose state id appears before."""
    missing: int
    """State ids of the file found in no shard."""
    solvers: dict
    """Rows by solver."""

    @property
    def ok(self) -> bool:
        return self.duplicates == 0 and self.missing == 0 and self.unique == self.states == self.samples


@dataclass(frozen=True)
class Result:
    progress: Progress
    check: Check
    resubmitted: int
    """Calls submitted again after their worker died."""


class OfflineError(RuntimeError):
    """Labelling cannot go on; the message says why and what to do."""


# -- ordering -------------------------------------------------------------------
def neighbour_order(states: np.ndarray, scale) -> np.ndarray:
    """A permutation of ``states`` that visits each next the nearest not yet visited (from the first)."""
    z = np.asarray(states, dtype=float) / np.asarray(scale, dtype=float)
    n = len(z)
    order = np.empty(n, np.int64)
    left = np.arange(n)
    current = 0
    for i in range(n):
        order[i] = left[current]
        last = z[left[current]]
        left = np.delete(left, current)
        if len(left):
            current = int(np.argmin(((z[left] - last) ** 2).sum(axis=1)))
    return order


def pending_chunks(count: int, done: np.ndarray, chunk: int) -> list[np.ndarray]:
    """The ids not ``done`` (a bool mask of ``count``), per aligned block of ``chunk`` ids, in id order."""
    out = []
    for start in range(0, count, chunk):
        todo = np.flatnonzero(~done[start:start + chunk]) + start
        if len(todo):
            out.append(todo)
    return out


# -- the label directory ------------------------------------------------------------
def shard_meta(states: StateFile, expert: dict) -> dict:
    return {"board": states.layout.name, "source": "offline", "labeller": "expert", "states_file": str(states.path),
            "states_digest": states.digest, "states": states.count, "expert": expert}


def done_ids(out: Path, states: StateFile, expert: dict | None = None) -> np.ndarray:
    """The state ids already labelled in ``out`` (after cutting off a torn last frame), as a bool mask.

    With ``expert`` (the settings this run labels with), every shard must have been written with the
    same settings: a resumed directory holds the labels of one expert, never of two."""
    done = np.zeros(states.count, bool)
    for path in sorted(out.glob(f"*{dataset.SUFFIX}")) if out.is_dir() else []:
        cut = dataset.truncate_torn_tail(path)
        if cut:
            log.warning("label: %s ended in a torn frame (an interrupted write); cut %d bytes, its states are labelled again",
                        path, cut)
    if not out.is_dir() or not any(out.glob(f"*{dataset.SUFFIX}")):
        return done
    for header in dataset.headers([out]):
        digest = header.get("meta", {}).get("states_digest")
        if digest != states.digest:
            raise OfflineError(
                f"{out} holds labels of another states file ({header.get('meta', {}).get('states_file', '?')}, "
                f"{digest}); label {states.path} into a new directory, or pass the states file those labels came from")
        written = header.get("meta", {}).get("expert")
        changed = _differences(written, expert) if expert is not None and written is not None else []
        if changed:
            raise OfflineError(
                f"{out} holds labels of an expert with other settings ({', '.join(changed[:6])} differ); "
                "resume with the same --expert-config (and labyrinth-dagger version) as the first run (one "
                "begun without --expert-config before the fast expert became the default: "
                "--expert-config deploy/experts/reference.json), or label into a new directory")
    ids = dataset.read([out]).state_id
    if len(ids) and (ids.min() < 0 or ids.max() >= states.count):
        raise OfflineError(f"{out}: state ids outside 0..{states.count - 1}; the directory is not from this states file")
    counts = np.bincount(ids, minlength=states.count)
    if np.any(counts > 1):
        raise OfflineError(f"{out}: {int((counts > 1).sum())} state ids appear more than once; "
                           "the directory was written by something else than `labyrinth label`")
    done[ids] = True
    return done


def _plain(value):
    """``value`` as it reads back from a shard header (tuples become lists)."""
    return json.loads(json.dumps(value))


def _differences(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Dotted names of the fields where the nested settings ``a`` and ``b`` differ, sorted (none: the same)."""
    out = []
    for key in sorted(set(a) | set(b)):
        x, y = a.get(key), b.get(key)
        if isinstance(x, dict) and isinstance(y, dict):
            out += _differences(x, y, f"{prefix}{key}.")
        elif _plain(x) != _plain(y):
            out.append(f"{prefix}{key}")
    return out


def check(out: Path, states: StateFile) -> Check:
    """Count every state id across the shards of ``out`` (read again from disk)."""
    samples = dataset.read([out])
    ids = samples.state_id
    valid = ids[(ids >= 0) & (ids < states.count)]
    counts = np.bincount(valid, minlength=states.count)
    names, per = np.unique(samples.solver_names(), return_counts=True)
    return Check(states=states.count, samples=len(ids), unique=int((counts > 0).sum()),
                 duplicates=int(len(ids) - (counts > 0).sum()), missing=int((counts == 0).sum()),
                 solvers={str(k): int(v) for k, v in zip(names, per)})


def to_samples(labels: LabelledBatch, states: StateFile) -> Samples:
    """Dataset rows of one labelled chunk: the episode of a state is its path point, its step its place there."""
    ids = np.asarray(labels.state_ids, np.int64)
    path = np.asarray(states.records["path"][ids], np.int64)
    tag = f"offline-{states.digest}"
    episodes = np.fromiter((episode_id(tag, int(p)) for p in path), np.int64, len(path))
    first = np.searchsorted(states.records["path"], path)  # ids are ordered along the path
    return Samples.build(labels.states, labels.commands, episode=episodes, step=(ids - first).astype(np.int32),
                         source="offline", solver=labels.solvers, status=labels.statuses, solve_ms=labels.solve_ms,
                         warm=labels.warm, policy_version=NO_POLICY, state_id=ids, waypoint=labels.waypoints,
                         teacher=labels.teacher)


class DirectoryLock:
    """An exclusive lock on a label directory for one labelling run (a second run on it is refused)."""

    def __init__(self, out: Path):
        self.path = Path(out) / ".label.lock"
        self._file = None

    def __enter__(self) -> "DirectoryLock":
        import fcntl

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "a+")
        try:
            fcntl.flock(self._file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._file.close()
            raise OfflineError(f"{self.path.parent}: another `labyrinth label` is writing here; "
                               "wait for it to end (or stop it) before resuming") from None
        return self

    def __exit__(self, *exc) -> None:
        if self._file is not None:
            self._file.close()


# -- the loop -----------------------------------------------------------------------
def label_states(states: StateFile, backend: Backend, out: Path, config: OfflineConfig | None = None, *,
                 expert: dict | None = None, on_progress: Callable[[Progress], None] | None = None,
                 on_labels: Callable[[LabelledBatch], None] | None = None) -> Result:
    """Label every state of ``states`` not yet in ``out``; see the module docstring."""
    c = config or OfflineConfig()
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OfflineError(f"{out}: exists and is not a directory; pass a directory for the labels")
    with DirectoryLock(out):
        try:
            return _label(states, backend, out, c, expert, on_progress, on_labels)
        except NoWorkersError:
            raise OfflineError("label: every worker was given up (they kept failing); what was labelled is kept, "
                               "check the nodes and rerun the same command to continue") from None


def _label(states, backend, out, c, expert, on_progress, on_labels) -> Result:
    done = done_ids(out, states, expert)
    resumed = int(done.sum())
    chunks = pending_chunks(states.count, done, c.chunk)
    dispatcher = Dispatcher(backend, max_in_flight=c.max_in_flight, give_up_after=c.give_up_after,
                            retry_backoff_s=c.retry_backoff_s)
    decoder = wire.Decoder(LabelledBatch, where="offline labels")
    window = (c.max_in_flight + c.ahead) * len(dispatcher.workers)
    counts = {"done": 0, "fallback": 0, "failed": 0}
    t0 = time.monotonic()
    last_result = t0

    def progress() -> Progress:
        return Progress(total=states.count, resumed=resumed, done=counts["done"], fallback=counts["fallback"],
                        failed=counts["failed"], elapsed_s=time.monotonic() - t0, workers=dispatcher.live_workers)

    log.info("label: %d of %d states already labelled in %s; %d chunks to go on %d workers",
             resumed, states.count, out, len(chunks), len(dispatcher.workers))
    writer = ShardWriter(out, prefix=PREFIX, shard_samples=c.shard_samples, meta=shard_meta(states, expert or {}))
    try:
        following = iter(enumerate(chunks))
        exhausted = False
        if on_progress:
            on_progress(progress())
        while True:
            while not exhausted and dispatcher.queued + dispatcher.in_flight < window:
                item = next(following, None)
                if item is None:
                    exhausted = True
                    break
                batch = _batch(states, item[1], c)
                dispatcher.add(batch, wire.encode(batch))
            if exhausted and dispatcher.pending_states == 0:
                break
            for _, payload in dispatcher.pump(0.2):
                labels = decoder.decode(payload, "worker result")
                if labels is None:
                    raise OfflineError("label: a worker returned a result that does not decode; "
                                       "run the same labyrinth-dagger version on every node")
                writer.append(to_samples(labels, states))
                last_result = time.monotonic()
                counts["done"] += len(labels.state_ids)
                counts["fallback"] += sum(s == LMPC for s in labels.solvers)
                counts["failed"] += sum(s == NONE for s in labels.solvers)
                if on_labels:
                    on_labels(labels)
                if on_progress:
                    on_progress(progress())
            if dispatcher.in_flight and time.monotonic() - last_result > c.stall_s:
                raise OfflineError(f"label: no chunk came back for {c.stall_s:.0f} s with {dispatcher.in_flight} calls in "
                                   "flight (workers lost and not restarted?); rerun the same command to continue")
    finally:
        writer.close()
    return Result(progress(), check(out, states), dispatcher.resubmitted)


def _batch(states: StateFile, ids: np.ndarray, c: OfflineConfig) -> StateBatch:
    chosen, waypoints = states.take(ids)
    if c.order == "neighbours":
        order = neighbour_order(chosen, c.order_scale)
        ids, chosen, waypoints = ids[order], chosen[order], waypoints[order]
    first = int(ids.min())
    return StateBatch(rig=RIG, seq=first // c.chunk, state_ids=ids.astype(np.int64), episode=first,
                      steps=np.arange(len(ids), dtype=np.int32), waypoints=waypoints.astype(np.int32),
                      states=chosen.astype(np.float32), policy_version=NO_POLICY, time=time.time(), urgent=False)
