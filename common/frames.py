"""The checksummed frame of the project's files, and their atomic save.

A frame is ``u32 length, u32 crc32`` (little-endian) followed by ``length``
payload bytes; dataset shards (:mod:`common.files.dataset`) are a sequence of them,
a states file (:mod:`common.files.statefile`) starts with one. A file is saved
through a temporary file beside it, synced and renamed into place, so a
reader sees the old file or the new one, never half of one (model files,
mixture files, states files).
"""
from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path

HEADER = struct.Struct("<II")
"""A frame's length and CRC-32."""


def frame(payload: bytes) -> bytes:
    """``payload`` as one frame."""
    return HEADER.pack(len(payload), zlib.crc32(payload)) + payload


def intact(payload: bytes, crc: int) -> bool:
    """Whether ``payload`` has the CRC-32 its frame recorded."""
    return zlib.crc32(payload) == crc


def atomic_write(path: str | Path, *parts: bytes) -> Path:
    """Write ``parts`` one after the other to ``path`` through a synced temporary file, renamed into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            for part in parts:
                f.write(part)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
