"""Labelled (state, command) pairs in append-only shards that survive a crash.

A dataset is a directory of shard files ``<prefix>-000000.lds``, ... . A shard
is ``MAGIC`` followed by frames; a frame is ``u32 length, u32 crc32`` and a
:mod:`common.codec` payload. The first frame is the shard's header (schema
version, creation time, the writer's metadata); every later frame is one
chunk of samples as columns: the visited states, the labels, and each row's
provenance (episode, step, source, the policy version that visited the state,
the labelling solver, its status, solve time and warm start, a state number,
and the teacher: which expert, by its settings, gave the label).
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
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np

from common import codec
from common.frames import HEADER as _FRAME
from common.frames import frame as _frame
from common.frames import intact
from common.solvers import LABEL_SOLVERS
from common.samples import (  # noqa: F401  (re-exported: the shards' row type and its constants)
    COLUMNS, NO_POLICY, NO_STATE_ID, SCHEMA_VERSION, SOURCES, UNLABELLED, V2_COLUMNS, DatasetError, Samples,
    concat, episode_id, episode_seed,
)

log = logging.getLogger(__name__)

SCHEMA = "labyrinth-dataset"
READABLE_VERSIONS = (1, 2, 3)
"""Version 1 shards (no per-row provenance) still read, with unknown status and solve time; version 1 and 2
shards with an unknown teacher."""
MAGIC = b"LABYDS\x00\x01"
SUFFIX = ".lds"
_MAX_FRAME = 1 << 30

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


def truncate_torn_tail(path: str | Path) -> int:
    """Cut a torn last frame (a write interrupted by a crash) off the shard at ``path``; the bytes cut.

    Only a torn tail is cut (a shard torn inside its header holds no samples and
    is removed). A frame damaged inside the shard stays: readers skip it, and
    cutting there would drop the good frames after it.
    """
    path = Path(path)
    data = path.read_bytes()
    if len(data) < len(MAGIC) and MAGIC.startswith(data):
        path.unlink()  # created, then the crash: not even the magic bytes, nothing to keep
        return len(data)
    if not data.startswith(MAGIC):
        raise DatasetError(f"shard {path}: not a labyrinth dataset shard (bad magic bytes); is this the right file?")
    _, damage = _scan(data, len(MAGIC))
    torn = [d for d in damage if d.offset + d.length == len(data) and d.what.startswith("torn tail")]
    if not torn:
        return 0
    cut = torn[-1].offset
    if cut == len(MAGIC):
        path.unlink()  # the header itself is torn: the shard never held a sample
        return len(data)
    with open(path, "r+b") as f:
        f.truncate(cut)
        f.flush()
        os.fsync(f.fileno())
    return len(data) - cut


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


def read_by_board(paths: Iterable[str | Path]) -> dict[str | None, Samples]:
    """The samples of the shards named by ``paths``, per the board their header names (None: a shard naming none),
    in the order the boards are first met: each sample's board is its shard's."""
    parts: dict[str | None, list[Samples]] = {}
    for path in shard_paths(paths):
        header, chunks = read_shard(path)
        board = header.get("meta", {}).get("board")
        parts.setdefault(None if board is None else str(board), []).extend(chunks)
    return {board: concat(chunks) for board, chunks in parts.items()}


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
        if not intact(data[start:end], crc):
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


def summary(paths: Iterable[str | Path]) -> dict:
    """What a dataset holds: samples, distinct states (by episode and state id), counts by solver, source and
    teacher, boards.

    Where the shards name the states file they label (``labyrinth label``), also
    how many of its states are missing and how many rows repeat a state id.
    """
    shards = shard_paths(paths)
    samples = read(shards)
    metas = [h.get("meta", {}) for h in headers(shards)]
    numbered = samples.state_keys()
    unique = np.unique(numbered, axis=0)
    solvers = dict.fromkeys(LABEL_SOLVERS, 0)
    names, counts = np.unique(samples.solver_names(), return_counts=True)
    solvers.update({str(k): int(v) for k, v in zip(names, counts)})
    sources = {name: int((samples.source == i).sum()) for i, name in enumerate(SOURCES)}
    out = {"samples": len(samples), "unique_states": int(len(unique)), "repeated_state_ids": int(len(numbered) - len(unique)),
           "solvers": solvers, "sources": sources, "teachers": samples.teacher_counts(),
           "trainable": int(samples.trainable.sum()),
           "boards": sorted({str(m["board"]) for m in metas if "board" in m}), "shards": len(shards)}
    expected = {(m.get("states_digest"), m.get("states")) for m in metas if "states_digest" in m}
    if len(expected) == 1:
        digest, count = expected.pop()
        ids = np.unique(samples.state_id)  # a states file numbers its states once, across all its chunks
        inside = ids[(ids >= 0) & (ids < count)]
        out.update(states_file=next(m.get("states_file") for m in metas if "states_digest" in m), states_digest=digest,
                   states=int(count), missing=int(count - len(inside)))
    return out
