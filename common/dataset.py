"""Labelled (state, command) pairs in append-only shards that survive a crash.

A dataset is a directory of shard files ``<prefix>-000000.lds``, ... . A shard
is ``MAGIC`` followed by frames; a frame is ``u32 length, u32 crc32`` and a
:mod:`common.codec` payload. The first frame is the shard's header (schema
version, creation time, the writer's metadata); every later frame is one
chunk of samples as columns.

The writer appends one frame per :meth:`ShardWriter.append` and flushes it.
When a shard is full it is synced and closed for good, and the next append
starts a new file, so closed shards are never written again. A crash in the
middle of a frame leaves a torn tail in the shard being written: the reader
keeps that shard's complete frames, skips the tail with a warning, and reads
every other shard in full. Both pipelines (offline collection, online DAgger)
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
SCHEMA_VERSION = 1
MAGIC = b"LABYDS\x00\x01"
SUFFIX = ".lds"
SOURCES = ("offline", "online")
"""How the visited state was produced: by the expert's own rollouts, or by the learner's policy (DAgger)."""
NO_POLICY = -1
"""``policy_version`` of states visited by the expert itself rather than by a network."""
_FRAME = struct.Struct("<II")
_MAX_FRAME = 1 << 30


class DatasetError(ValueError):
    """A dataset path or shard that cannot be read; the message names the file."""


@dataclass(frozen=True)
class Samples:
    """A batch of labelled states, column by column (all of length ``n``)."""

    states: np.ndarray
    """(n, 6) float32 state estimates (x, y, vx, vy, alpha, beta) that were visited."""
    commands: np.ndarray
    """(n, 2) float32 tilt-rate commands the labelling solver chose (rad/s)."""
    episode: np.ndarray
    """(n,) int64 episode identifier (its seed)."""
    step: np.ndarray
    """(n,) int32 control step within the episode."""
    policy_version: np.ndarray
    """(n,) int32 version of the policy that visited the state; NO_POLICY for the expert."""
    source: np.ndarray
    """(n,) uint8 index into SOURCES."""
    solver: np.ndarray
    """(n,) uint8 index into ``solvers``: which solver labelled the state."""
    solvers: tuple[str, ...] = field(default=())
    """Names of the labelling solvers that ``solver`` indexes."""

    def __post_init__(self) -> None:
        n = len(self.states)
        if self.states.shape != (n, 6) or self.commands.shape != (n, 2):
            raise DatasetError(f"samples: states must be (n, 6) and commands (n, 2), got {self.states.shape} and {self.commands.shape}")
        for name in ("episode", "step", "policy_version", "source", "solver"):
            if getattr(self, name).shape != (n,):
                raise DatasetError(f"samples: {name} must have shape ({n},), got {getattr(self, name).shape}")
        if n and (int(self.source.max()) >= len(SOURCES) or int(self.solver.max()) >= len(self.solvers)):
            raise DatasetError(f"samples: source or solver code out of range (sources {SOURCES}, solvers {self.solvers})")

    def __len__(self) -> int:
        return len(self.states)

    @classmethod
    def labelled(
        cls,
        states: np.ndarray,
        commands: np.ndarray,
        episode: np.ndarray | int,
        step: np.ndarray,
        *,
        source: str,
        solver: str,
        policy_version: np.ndarray | int = NO_POLICY,
    ) -> "Samples":
        """Samples from one source and one solver; scalars broadcast to every row."""
        if source not in SOURCES:
            raise DatasetError(f"samples: unknown source {source!r}; use one of {SOURCES}")
        n = len(states)
        return cls(
            states=np.asarray(states, np.float32).reshape(n, 6),
            commands=np.asarray(commands, np.float32).reshape(n, 2),
            episode=np.broadcast_to(np.asarray(episode, np.int64), (n,)).copy(),
            step=np.asarray(step, np.int32).reshape(n),
            policy_version=np.broadcast_to(np.asarray(policy_version, np.int32), (n,)).copy(),
            source=np.full(n, SOURCES.index(source), np.uint8),
            solver=np.zeros(n, np.uint8),
            solvers=(solver,),
        )

    def solver_names(self) -> np.ndarray:
        """(n,) the labelling solver of each row, by name."""
        return np.asarray(self.solvers, dtype=object)[self.solver] if len(self) else np.zeros(0, object)

    def to_columns(self) -> dict:
        return {
            "states": self.states, "commands": self.commands, "episode": self.episode, "step": self.step,
            "policy_version": self.policy_version, "source": self.source, "solver": self.solver,
            "solvers": list(self.solvers),
        }

    @classmethod
    def from_columns(cls, columns: dict) -> "Samples":
        try:
            return cls(
                states=np.asarray(columns["states"], np.float32),
                commands=np.asarray(columns["commands"], np.float32),
                episode=np.asarray(columns["episode"], np.int64),
                step=np.asarray(columns["step"], np.int32),
                policy_version=np.asarray(columns["policy_version"], np.int32),
                source=np.asarray(columns["source"], np.uint8),
                solver=np.asarray(columns["solver"], np.uint8),
                solvers=tuple(str(s) for s in columns["solvers"]),
            )
        except (KeyError, TypeError) as exc:
            raise DatasetError(f"samples frame lacks or mistypes a column ({exc})") from None


def concat(parts: Sequence[Samples]) -> Samples:
    """One batch from several, with their solver vocabularies merged."""
    solvers = tuple(dict.fromkeys(name for p in parts for name in p.solvers))
    if not parts:
        empty = np.zeros(0)
        return Samples(empty.reshape(0, 6).astype(np.float32), empty.reshape(0, 2).astype(np.float32),
                       empty.astype(np.int64), empty.astype(np.int32), empty.astype(np.int32),
                       empty.astype(np.uint8), empty.astype(np.uint8), ())
    remapped = [np.asarray([solvers.index(s) for s in p.solvers], np.uint8)[p.solver] if len(p) else p.solver for p in parts]
    cat = lambda name: np.concatenate([getattr(p, name) for p in parts])  # noqa: E731
    return Samples(cat("states"), cat("commands"), cat("episode"), cat("step"), cat("policy_version"),
                   cat("source"), np.concatenate(remapped).astype(np.uint8), solvers)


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
    """A shard's header and its complete frames; a torn or corrupt tail is skipped with a warning."""
    path = Path(path)
    data = path.read_bytes()
    if not data.startswith(MAGIC):
        raise DatasetError(f"shard {path}: not a labyrinth dataset shard (bad magic bytes); is this the right file?")
    frames, torn_at = _frames(data, len(MAGIC))
    if not frames:
        raise DatasetError(f"shard {path}: header frame missing or corrupt")
    header = _header(path, frames[0])
    chunks = []
    for i, payload in enumerate(frames[1:], start=1):
        try:
            chunks.append(Samples.from_columns(codec.decode(payload)))
        except (codec.CodecError, DatasetError) as exc:
            log.warning("shard %s: frame %d is malformed (%s); skipping it and the rest of the shard", path, i, exc)
            torn_at = None
            break
    if torn_at is not None:
        log.warning("shard %s: torn tail at byte %d of %d (an interrupted write); kept %d complete frames",
                    path, torn_at, len(data), len(chunks))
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
            frames, _ = _frames(head + f.read(length), len(MAGIC))
        if not frames:
            raise DatasetError(f"shard {path}: header frame missing or corrupt")
        out.append(_header(path, frames[0]))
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


def _frames(data: bytes, offset: int) -> tuple[list[bytes], int | None]:
    """Complete, checksummed frames from ``offset``, and where a torn tail starts (None if clean)."""
    frames = []
    while offset < len(data):
        if offset + _FRAME.size > len(data):
            return frames, offset
        length, crc = _FRAME.unpack_from(data, offset)
        start, end = offset + _FRAME.size, offset + _FRAME.size + length
        if length > _MAX_FRAME or end > len(data) or zlib.crc32(data[start:end]) != crc:
            return frames, offset
        frames.append(data[start:end])
        offset = end
    return frames, None


def _header(path: Path, payload: bytes) -> dict:
    try:
        header = codec.decode(payload)
    except codec.CodecError as exc:
        raise DatasetError(f"shard {path}: unreadable header ({exc})") from None
    if not isinstance(header, dict) or header.get("schema") != SCHEMA:
        raise DatasetError(f"shard {path}: header does not describe a {SCHEMA} shard")
    if header.get("version") != SCHEMA_VERSION:
        raise DatasetError(
            f"shard {path}: schema version {header.get('version')} but this build reads version {SCHEMA_VERSION}; "
            "convert the dataset or use a matching build"
        )
    return header
