"""Labelled (state, command) pairs in append-only shards that survive a crash.

A dataset is a directory of shard files ``<prefix>-000000.lds``, ... . A shard
is ``MAGIC`` followed by frames; a frame is ``u32 length, u32 crc32`` and a
:mod:`common.codec` payload. The first frame is the shard's header (schema
version, creation time, the writer's metadata); every later frame is one
chunk of samples as columns: the visited states, the labels, and each row's
provenance (episode, step, source, the policy version that visited the state,
the labelling solver, its status, solve time and warm start, a state number).
A state no solver could label is kept with NaN commands and solver ``none``,
and never trained on (:attr:`Samples.trainable`).

The writer appends one frame per :meth:`ShardWriter.append` and flushes it.
When a shard is full it is synced and closed for good, and the next append
starts a new file, so closed shards are never written again. A crash in the
middle of a frame leaves a torn tail in the shard being written: the reader
keeps that shard's complete frames, skips the tail with a warning, and reads
every other shard in full. A frame damaged later (it fails its checksum with
frames after it) is skipped alone, and the warning says how many samples
were lost. Both pipelines (offline collection, online DAgger)
write this one format.
"""
from __future__ import annotations

import logging
import os
import struct
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from common import codec

log = logging.getLogger(__name__)

SCHEMA = "labyrinth-dataset"
SCHEMA_VERSION = 2
READABLE_VERSIONS = (1, 2)
"""Version 1 shards (no per-row provenance) still read, with unknown status and solve time."""
MAGIC = b"LABYDS\x00\x01"
SUFFIX = ".lds"
SOURCES = ("offline", "online")
"""How the visited state was produced: by the expert's own rollouts, or by the learner's policy (DAgger)."""
NO_POLICY = -1
"""``policy_version`` of states visited by the expert itself rather than by a network."""
NO_STATE_ID = -1
"""``state_id`` of rows that were not numbered."""
UNLABELLED = "none"
"""The solver name of a state that no solver could label: kept, never trained on."""
_FRAME = struct.Struct("<II")
_MAX_FRAME = 1 << 30

# Columns: name -> (dtype, trailing shape). Vocabulary columns index a per-frame tuple of names.
COLUMNS = {
    "states": (np.float32, (6,)),
    "commands": (np.float32, (2,)),
    "episode": (np.int64, ()),
    "step": (np.int32, ()),
    "policy_version": (np.int32, ()),
    "source": (np.uint8, ()),
    "solver": (np.uint8, ()),
    "status": (np.uint8, ()),
    "solve_ms": (np.float32, ()),
    "warm": (np.bool_, ()),
    "state_id": (np.int64, ()),
    "waypoint": (np.int32, ()),
}
V2_COLUMNS = ("status", "solve_ms", "warm", "state_id", "waypoint")
"""Columns version 1 shards lack (filled with their defaults)."""


def episode_id(run: str, seed: int) -> int:
    """A dataset-wide episode id: 31 bits of the run's hash above the 32-bit episode seed.

    Two runs that write into one dataset (two ``collect`` calls, an online run next to an
    offline one) then never share an episode id, while the seed stays readable
    (``id & 0xFFFFFFFF``).
    """
    if not 0 <= seed < 1 << 32:
        raise ValueError(f"episode seed {seed} must lie in [0, 2**32)")
    tag = zlib.crc32(run.encode()) & 0x7FFFFFFF
    return (tag << 32) | seed


def episode_seed(episode: int) -> int:
    """The episode seed inside an :func:`episode_id`."""
    return int(episode) & 0xFFFFFFFF


class DatasetError(ValueError):
    """A dataset path or shard that cannot be read; the message names the file."""


@dataclass(frozen=True)
class Samples:
    """A batch of labelled states, column by column (all of length ``n``), with each row's provenance."""

    states: np.ndarray
    """(n, 6) float32 state estimates (x, y, vx, vy, alpha, beta) that were visited."""
    commands: np.ndarray
    """(n, 2) float32 tilt-rate commands the labelling solver chose (rad/s); NaN where none could."""
    episode: np.ndarray
    """(n,) int64 episode identifier, unique across the runs that write one dataset."""
    step: np.ndarray
    """(n,) int32 control step within the episode."""
    policy_version: np.ndarray
    """(n,) int32 version of the policy that visited the state; NO_POLICY for the expert."""
    source: np.ndarray
    """(n,) uint8 index into SOURCES."""
    solver: np.ndarray
    """(n,) uint8 index into ``solvers``: which solver labelled the state (UNLABELLED: none could)."""
    solvers: tuple[str, ...] = field(default=())
    """Names of the labelling solvers that ``solver`` indexes."""
    status: np.ndarray | None = None
    """(n,) uint8 index into ``statuses``: the labelling solver's status (``ok`` or what failed)."""
    statuses: tuple[str, ...] = ("ok",)
    """Names that ``status`` indexes."""
    solve_ms: np.ndarray | None = None
    """(n,) float32 wall time of the label's solves (ms; NaN when unknown)."""
    warm: np.ndarray | None = None
    """(n,) bool: whether the solver was warm-started."""
    state_id: np.ndarray | None = None
    """(n,) int64 number of the state in its source (NO_STATE_ID when not numbered)."""
    waypoint: np.ndarray | None = None
    """(n,) int32 the last waypoint reached, as the labeller was told (its reference depends on it; -1: unknown)."""

    def __post_init__(self) -> None:
        n = len(self.states)
        defaults = {"status": np.zeros(n, np.uint8), "solve_ms": np.full(n, np.nan, np.float32),
                    "warm": np.zeros(n, bool), "state_id": np.full(n, NO_STATE_ID, np.int64),
                    "waypoint": np.full(n, -1, np.int32)}
        for name, value in defaults.items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        for name, (dtype, shape) in COLUMNS.items():
            column = getattr(self, name)
            if not isinstance(column, np.ndarray) or column.shape != (n, *shape):
                got = getattr(column, "shape", type(column).__name__)
                raise DatasetError(f"samples: column {name} must have shape {(n, *shape)}, got {got}")
            if column.dtype != dtype:
                raise DatasetError(f"samples: column {name} must be {np.dtype(dtype)}, got {column.dtype}")
        if n and (int(self.source.max()) >= len(SOURCES) or int(self.solver.max()) >= len(self.solvers)
                  or int(self.status.max()) >= len(self.statuses)):
            raise DatasetError(
                f"samples: source, solver or status code out of range (sources {SOURCES}, solvers {self.solvers}, "
                f"statuses {self.statuses})")

    def __len__(self) -> int:
        return len(self.states)

    @classmethod
    def build(
        cls,
        states: np.ndarray,
        commands: np.ndarray,
        *,
        episode: np.ndarray | int,
        step: np.ndarray,
        source: str,
        solver: str | Sequence[str],
        status: str | Sequence[str] = "ok",
        solve_ms: np.ndarray | float = np.nan,
        warm: np.ndarray | bool = False,
        policy_version: np.ndarray | int = NO_POLICY,
        state_id: np.ndarray | int = NO_STATE_ID,
        waypoint: np.ndarray | int = -1,
    ) -> "Samples":
        """Samples from plain values; scalars broadcast to every row, names are encoded as vocabularies."""
        if source not in SOURCES:
            raise DatasetError(f"samples: unknown source {source!r}; use one of {SOURCES}")
        n = len(states)
        solver_codes, solvers = _vocabulary(solver, n)
        status_codes, statuses = _vocabulary(status, n)
        full = lambda v, dtype: np.broadcast_to(np.asarray(v, dtype), (n,)).copy()  # noqa: E731
        return cls(
            states=np.asarray(states, np.float32).reshape(n, 6),
            commands=np.asarray(commands, np.float32).reshape(n, 2),
            episode=full(episode, np.int64),
            step=np.asarray(step, np.int32).reshape(n),
            policy_version=full(policy_version, np.int32),
            source=np.full(n, SOURCES.index(source), np.uint8),
            solver=solver_codes,
            solvers=solvers,
            status=status_codes,
            statuses=statuses,
            solve_ms=full(solve_ms, np.float32),
            warm=full(warm, bool),
            state_id=full(state_id, np.int64),
            waypoint=full(waypoint, np.int32),
        )

    @classmethod
    def labelled(cls, states: np.ndarray, commands: np.ndarray, episode: np.ndarray | int, step: np.ndarray, *,
                 source: str, solver: str, policy_version: np.ndarray | int = NO_POLICY) -> "Samples":
        """Samples from one source and one solver (every row labelled, status ``ok``)."""
        return cls.build(states, commands, episode=episode, step=step, source=source, solver=solver,
                         policy_version=policy_version)

    def solver_names(self) -> np.ndarray:
        """(n,) the labelling solver of each row, by name."""
        return np.asarray(self.solvers, dtype=object)[self.solver] if len(self) else np.zeros(0, object)

    def status_names(self) -> np.ndarray:
        """(n,) the labelling status of each row, by name."""
        return np.asarray(self.statuses, dtype=object)[self.status] if len(self) else np.zeros(0, object)

    @property
    def trainable(self) -> np.ndarray:
        """(n,) mask of rows a network may learn from: labelled by some solver, with finite commands."""
        labelled = self.solver != self.solvers.index(UNLABELLED) if UNLABELLED in self.solvers else np.ones(len(self), bool)
        return labelled & np.isfinite(self.commands).all(axis=1) & np.isfinite(self.states).all(axis=1)

    def take(self, index: np.ndarray) -> "Samples":
        """The rows ``index`` (a mask or integer indices), with the same vocabularies."""
        return Samples(**{name: getattr(self, name)[index] for name in COLUMNS},
                       solvers=self.solvers, statuses=self.statuses)

    def to_columns(self) -> dict:
        columns = {name: getattr(self, name) for name in COLUMNS}
        columns.update(solvers=list(self.solvers), statuses=list(self.statuses))
        return columns

    @classmethod
    def from_columns(cls, columns: dict, version: int = SCHEMA_VERSION) -> "Samples":
        """Samples from a decoded frame; a column of the wrong dtype or shape raises DatasetError."""
        if not isinstance(columns, dict):
            raise DatasetError(f"samples frame is a {type(columns).__name__}, not a table of columns")
        names = [n for n in COLUMNS if n not in V2_COLUMNS or (version >= 2 and n in columns)]
        missing = [n for n in names + ["solvers"] if n not in columns]
        if missing:
            raise DatasetError(f"samples frame lacks the column(s) {missing}")
        values = {}
        for name in names:
            dtype, _ = COLUMNS[name]
            column = columns[name]
            if not isinstance(column, np.ndarray) or not np.can_cast(column.dtype, dtype, casting="same_kind"):
                got = column.dtype if isinstance(column, np.ndarray) else type(column).__name__
                raise DatasetError(f"samples frame: column {name} holds {got}, expected {np.dtype(dtype)}")
            values[name] = column.astype(dtype, copy=False)
        try:
            vocab = {"solvers": tuple(str(v) for v in columns["solvers"])}
            if version >= 2:
                vocab["statuses"] = tuple(str(v) for v in columns["statuses"])
            else:
                vocab["statuses"] = ("unknown",)
        except (KeyError, TypeError) as exc:
            raise DatasetError(f"samples frame lacks or mistypes a vocabulary ({exc})") from None
        return cls(**values, **vocab)


def _vocabulary(names: str | Sequence[str], n: int) -> tuple[np.ndarray, tuple[str, ...]]:
    """uint8 codes and the vocabulary of one name per row (or one name for all)."""
    if isinstance(names, str):
        return np.zeros(n, np.uint8), (names,)
    names = [str(v) for v in names]
    if len(names) != n:
        raise DatasetError(f"samples: {len(names)} names for {n} rows")
    vocab = tuple(dict.fromkeys(names))
    if len(vocab) > 255:
        raise DatasetError("samples: more than 255 distinct solver or status names in one batch")
    index = {v: i for i, v in enumerate(vocab)}
    return np.fromiter((index[v] for v in names), np.uint8, n), vocab


def concat(parts: Sequence[Samples]) -> Samples:
    """One batch from several, with their vocabularies merged."""
    parts = [p for p in parts if len(p)] or list(parts[:1])
    if not parts:
        return Samples.build(np.zeros((0, 6)), np.zeros((0, 2)), episode=0, step=np.zeros(0), source=SOURCES[0],
                             solver=())
    merged = {}
    for vocab, codes in (("solvers", "solver"), ("statuses", "status")):
        names = tuple(dict.fromkeys(name for p in parts for name in getattr(p, vocab)))
        remapped = [np.asarray([names.index(s) for s in getattr(p, vocab)], np.uint8)[getattr(p, codes)] for p in parts]
        merged[vocab], merged[codes] = names, np.concatenate(remapped).astype(np.uint8)
    columns = {name: np.concatenate([getattr(p, name) for p in parts]) for name in COLUMNS if name not in ("solver", "status")}
    return Samples(**columns, **merged)


class ShardWriter:
    """Appends samples to shards in ``directory``, one frame per :meth:`append`.

    ``with ShardWriter(path, meta={"board": "test"}) as w: w.append(samples)``
    """

    def __init__(self, directory: str | Path, *, prefix: str = "shard", shard_samples: int = 65536,
                 meta: dict | None = None, sync: bool = True):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.prefix = prefix
        self.shard_samples = shard_samples
        self.meta = dict(meta or {})
        self.sync = sync
        self._file = None
        self._in_shard = 0
        self.paths: list[Path] = []

    def append(self, samples: Samples) -> None:
        """Write ``samples`` as one flushed frame, starting a new shard when the current one is full."""
        if len(samples) == 0:
            return
        if self._file is None:
            self._open()
        self._file.write(_frame(codec.encode(samples.to_columns())))
        self._file.flush()
        self._in_shard += len(samples)
        if self._in_shard >= self.shard_samples:
            self._close_shard()

    def close(self) -> None:
        """Sync and close the shard being written (nothing is lost if this is never called but the last frame)."""
        self._close_shard()

    def __enter__(self) -> "ShardWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _open(self) -> None:
        taken = {p.name for p in self.directory.glob(f"{self.prefix}-*{SUFFIX}")}
        index = 0
        while f"{self.prefix}-{index:06d}{SUFFIX}" in taken:
            index += 1
        path = self.directory / f"{self.prefix}-{index:06d}{SUFFIX}"
        self._file = open(path, "xb")  # never overwrite a shard
        header = {"schema": SCHEMA, "version": SCHEMA_VERSION, "created": time.time(), "meta": self.meta}
        self._file.write(MAGIC + _frame(codec.encode(header)))
        self._file.flush()
        self._in_shard = 0
        self.paths.append(path)

    def _close_shard(self) -> None:
        if self._file is None:
            return
        if self.sync:
            os.fsync(self._file.fileno())
        self._file.close()
        self._file = None


def shard_paths(paths: Iterable[str | Path]) -> list[Path]:
    """Every shard named by ``paths`` (shard files, or directories of shards), sorted within each directory."""
    found: list[Path] = []
    for raw in paths:
        path = Path(raw)
        if path.is_dir():
            shards = sorted(path.glob(f"*{SUFFIX}"))
            if not shards:
                raise DatasetError(f"dataset {path}: no *{SUFFIX} shards in this directory")
            found.extend(shards)
        elif path.is_file():
            found.append(path)
        else:
            raise DatasetError(f"dataset {path}: no such file or directory")
    return found


def read_shard(path: str | Path) -> tuple[dict, list[Samples]]:
    """A shard's header and its readable frames; what cannot be read is skipped with a warning.

    A torn tail (the frame being written when the writer died) loses that frame. A frame
    that fails its checksum with more frames after it was damaged after it was written:
    it is skipped and the frames after it are read. A frame that decodes to a malformed
    table is skipped alone. Each warning says how many bytes and about how many samples
    were lost (estimated from the sizes of the readable frames).
    """
    path = Path(path)
    data = path.read_bytes()
    if not data.startswith(MAGIC):
        raise DatasetError(f"shard {path}: not a labyrinth dataset shard (bad magic bytes); is this the right file?")
    frames, damage = _scan(data, len(MAGIC))
    if not frames or frames[0][0] != len(MAGIC):
        raise DatasetError(f"shard {path}: header frame missing or corrupt")
    header = _header(path, frames[0][1])
    chunks = []
    version = header["version"]
    for i, (offset, payload) in enumerate(frames[1:], start=1):
        try:
            chunks.append(Samples.from_columns(codec.decode(payload), version))
        except (codec.CodecError, DatasetError) as exc:
            size = _FRAME.size + len(payload)
            damage.append(_Damage(offset, size, f"frame {i} is malformed ({exc})", size))
    rate = _bytes_per_sample(frames[1:], chunks)
    for d in sorted(damage, key=lambda d: d.offset):
        log.warning("shard %s: %s at byte %d of %d: skipped %d bytes, about %d samples lost; kept %d readable frames",
                    path, d.what, d.offset, len(data), d.length, round((d.frame or d.length) / rate), len(chunks))
    return header, chunks


def headers(paths: Iterable[str | Path]) -> list[dict]:
    """The header of every shard named by ``paths`` (schema, version, created, the writer's meta)."""
    out = []
    for path in shard_paths(paths):
        with open(path, "rb") as f:
            head = f.read(len(MAGIC) + _FRAME.size)
            if not head.startswith(MAGIC) or len(head) < len(MAGIC) + _FRAME.size:
                raise DatasetError(f"shard {path}: not a labyrinth dataset shard (bad magic bytes)")
            length, _ = _FRAME.unpack_from(head, len(MAGIC))
            frames, _ = _scan(head + f.read(min(length, _MAX_FRAME)), len(MAGIC))
        if not frames:
            raise DatasetError(f"shard {path}: header frame missing or corrupt")
        out.append(_header(path, frames[0][1]))
    return out


def read(paths: Iterable[str | Path]) -> Samples:
    """All samples in the shards named by ``paths`` (files or directories)."""
    parts: list[Samples] = []
    for path in shard_paths(paths):
        _, chunks = read_shard(path)
        parts.extend(chunks)
    return concat(parts)


def _frame(payload: bytes) -> bytes:
    return _FRAME.pack(len(payload), zlib.crc32(payload)) + payload


@dataclass(frozen=True)
class _Damage:
    """Bytes of a shard that could not be read."""

    offset: int
    length: int
    """Bytes skipped."""
    what: str
    frame: int | None = None
    """Bytes of the lost frame by its own length field, when that is plausible (a torn frame is cut short)."""


_ROW_BYTES = sum(np.dtype(dtype).itemsize * int(np.prod(shape)) for dtype, shape in COLUMNS.values())
"""Bytes of one row's columns: the size estimate of lost samples when no frame could be read."""


def _scan(data: bytes, offset: int) -> tuple[list[tuple[int, bytes]], list[_Damage]]:
    """(offset, payload) of every checksummed frame from ``offset``, and what could not be read.

    A frame that fails its checksum but fits in the file, with data after it, is skipped
    (its length is trusted: the frames after it must pass their own checksums). A frame
    that runs past the end of the file, or whose length is absurd, ends the scan.
    """
    frames, damage = [], []
    while offset < len(data):
        if offset + _FRAME.size > len(data):
            damage.append(_Damage(offset, len(data) - offset, "torn tail (an interrupted write)"))
            break
        length, crc = _FRAME.unpack_from(data, offset)
        start, end = offset + _FRAME.size, offset + _FRAME.size + length
        if length > _MAX_FRAME or end > len(data):
            damage.append(_Damage(offset, len(data) - offset,
                                  "torn tail (an interrupted write, or a frame length damaged on disk)",
                                  _FRAME.size + length if length <= _MAX_FRAME else None))
            break
        if zlib.crc32(data[start:end]) != crc:
            what = ("corrupt frame (checksum mismatch with frames after it: damaged after it was written, "
                    "not torn by a crash)" if end < len(data) else "torn tail (an interrupted write)")
            damage.append(_Damage(offset, end - offset, what, end - offset))
        else:
            frames.append((offset, data[start:end]))
        offset = end
    return frames, damage


def _bytes_per_sample(frames: list[tuple[int, bytes]], chunks: list[Samples]) -> float:
    rows = sum(len(c) for c in chunks)
    if rows == 0:
        return float(_ROW_BYTES)
    return sum(_FRAME.size + len(p) for _, p in frames) / rows


def _header(path: Path, payload: bytes) -> dict:
    try:
        header = codec.decode(payload)
    except codec.CodecError as exc:
        raise DatasetError(f"shard {path}: unreadable header ({exc})") from None
    if not isinstance(header, dict) or header.get("schema") != SCHEMA:
        raise DatasetError(f"shard {path}: header does not describe a {SCHEMA} shard")
    if header.get("version") not in READABLE_VERSIONS:
        raise DatasetError(
            f"shard {path}: schema version {header.get('version')} but this build reads versions {READABLE_VERSIONS}; "
            "convert the dataset or use a matching build"
        )
    return header
