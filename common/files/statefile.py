"""States to be labelled offline, numbered and ordered along the path, read in chunks.

One file: ``MAGIC``, a ``u32 length, u32 crc32`` frame holding the header
(:mod:`common.codec`), zero padding to a multiple of 64 bytes, then one
fixed-size record per state in state-id order::

    state     6 x float32   x, y, vx, vy, alpha, beta
    waypoint  int32         last waypoint reached (the expert's context)
    path      int32         the path point the state belongs to

The header holds the board (its layout JSON, so a labeller on another machine
needs no file), the number of states, the CRC-32 of the records and whatever
the writer describes (the method's parameters, the run it came from). The
records are memory-mapped, so a labeller reads any chunk without loading the
rest. A truncated or damaged file, or one for another board, is refused with
a message saying which.
"""
from __future__ import annotations

import hashlib
import json
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common import codec, frames
from common import layout as layouts
from common.layout import Layout

SCHEMA = "labyrinth-states"
VERSION = 1
MAGIC = b"LABYST\x00\x01"
ALIGN = 64
RECORD = np.dtype([("state", "<f4", (6,)), ("waypoint", "<i4"), ("path", "<i4")])
_FRAME = frames.HEADER
_MAX_HEADER = 1 << 24


class StateFileError(ValueError):
    """A states file that cannot be used; the message names the file, the problem and the fix."""


def layout_digest(layout: Layout) -> str:
    """SHA-256 of a board's canonical layout JSON (two files of one board agree)."""
    return hashlib.sha256(json.dumps(layouts.to_dict(layout), sort_keys=True).encode()).hexdigest()


def write(path: str | Path, layout: Layout, states: np.ndarray, waypoints: np.ndarray, path_index: np.ndarray,
          meta: dict | None = None) -> Path:
    """Write the states file at ``path`` (through a temporary file, renamed when complete)."""
    path = Path(path)
    n = len(states)
    if states.shape != (n, 6) or waypoints.shape != (n,) or path_index.shape != (n,):
        raise ValueError(f"statefile: need (n, 6) states and (n,) waypoints and path points, got "
                         f"{states.shape}, {waypoints.shape}, {path_index.shape}")
    records = np.empty(n, RECORD)
    records["state"], records["waypoint"], records["path"] = states, waypoints, path_index
    body = records.tobytes()
    header = {"schema": SCHEMA, "version": VERSION, "created": time.time(), "count": n,
              "layout": layouts.to_dict(layout), "layout_sha256": layout_digest(layout),
              "records_crc32": zlib.crc32(body), "meta": dict(meta or {})}
    payload = codec.encode(header)
    head = MAGIC + frames.frame(payload)
    head += b"\x00" * (-len(head) % ALIGN)
    return frames.atomic_write(path, head, body)


@dataclass(frozen=True, eq=False)
class StateFile:
    """An opened states file: its header and memory-mapped records."""

    path: Path
    header: dict
    records: np.ndarray
    """(count,) structured records (``RECORD``), memory-mapped read-only."""
    layout: Layout

    @property
    def count(self) -> int:
        return len(self.records)

    @property
    def meta(self) -> dict:
        return self.header.get("meta", {})

    @property
    def digest(self) -> str:
        """Identifies the states: the records' CRC-32 with the count and the board."""
        return f"{self.header['layout_sha256'][:16]}-{self.count}-{self.header['records_crc32']:08x}"

    def chunk(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ids, states, waypoints) of state ids ``[start, stop)``, as float32 and int32 copies."""
        part = self.records[start:stop]
        return np.arange(start, start + len(part), dtype=np.int64), part["state"].copy(), part["waypoint"].copy()

    def take(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(states, waypoints) of the given state ids."""
        part = self.records[np.asarray(ids, np.int64)]
        return part["state"].copy(), part["waypoint"].copy()

    def check_board(self, layout: Layout) -> None:
        """StateFileError unless the file was made for ``layout``."""
        if self.header["layout_sha256"] != layout_digest(layout):
            raise StateFileError(
                f"states {self.path}: made for board {self.layout.name!r}, which differs from the board "
                f"{layout.name!r} given; pass --layout {self.layout.name} or augment a run on this board")


def open_states(path: str | Path, *, verify: bool = True) -> StateFile:
    """Open the states file at ``path``; ``verify`` checks the records' CRC-32 (one pass over the file)."""
    path = Path(path)
    hint = "write it again with `labyrinth augment`"
    try:
        with open(path, "rb") as f:
            head = f.read(len(MAGIC) + _FRAME.size)
            if not head.startswith(MAGIC):
                raise StateFileError(f"states {path}: not a states file of `labyrinth augment` (bad magic bytes)")
            if len(head) < len(MAGIC) + _FRAME.size:
                raise StateFileError(f"states {path}: truncated inside its header; {hint}")
            length, crc = _FRAME.unpack_from(head, len(MAGIC))
            payload = f.read(length) if length <= _MAX_HEADER else b""
        size = path.stat().st_size
    except FileNotFoundError:
        raise StateFileError(f"states {path}: no such file; make it with `labyrinth augment --run RUN --out {path}`") from None
    except IsADirectoryError:
        raise StateFileError(f"states {path}: is a directory, not a states file") from None
    if len(payload) != length or not frames.intact(payload, crc):
        raise StateFileError(f"states {path}: header damaged or truncated; {hint}")
    try:
        header = codec.decode(payload)
    except codec.CodecError as exc:
        raise StateFileError(f"states {path}: unreadable header ({exc}); {hint}") from None
    if not isinstance(header, dict) or header.get("schema") != SCHEMA:
        raise StateFileError(f"states {path}: the header does not describe a {SCHEMA} file")
    if header.get("version") != VERSION:
        raise StateFileError(f"states {path}: version {header.get('version')!r}, this build reads version {VERSION}; "
                             "augment the run again with this build")
    try:
        layout = layouts.from_dict(header["layout"], origin=f"states {path}")
        count = int(header["count"])
        int(header["records_crc32"])
    except (KeyError, TypeError, ValueError) as exc:
        raise StateFileError(f"states {path}: header lacks or mistypes a field ({exc}); {hint}") from None
    offset = len(MAGIC) + _FRAME.size + length
    offset += -offset % ALIGN
    expected = offset + count * RECORD.itemsize
    if size != expected:
        raise StateFileError(f"states {path}: {size} bytes, but {count} states need {expected} "
                             f"(the file is {'truncated' if size < expected else 'longer than its header says'}); {hint}")
    records = np.memmap(path, RECORD, mode="r", offset=offset, shape=(count,)) if count else np.zeros(0, RECORD)
    if verify and zlib.crc32(records.view(np.uint8) if count else b"") != header["records_crc32"]:
        raise StateFileError(f"states {path}: the records are damaged (checksum mismatch); {hint}")
    opened = StateFile(path, header, records, layout)
    bad = np.flatnonzero((records["waypoint"] < 0) | (records["waypoint"] >= len(layout.waypoints)))
    if len(bad):
        raise StateFileError(f"states {path}: state {int(bad[0])} names waypoint {int(records['waypoint'][bad[0]])}, "
                             f"but board {layout.name!r} has waypoints 0..{len(layout.waypoints) - 1}; {hint}")
    return opened
