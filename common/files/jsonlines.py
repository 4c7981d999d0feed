"""Append-only files of one JSON value a line, flushed line by line, that survive a crash of their writer.

The learner's batch ledger and the labeller service's journal are such files. A writer killed mid-line leaves a
torn last line: :func:`open_append` cuts it before the next line is written (else that line would be glued to
the fragment and unreadable), and :func:`read` skips any line that does not parse, with a warning::

    with open_append(path) as f:
        f.write(json.dumps(["rig-0", 4, 30]) + "\\n"); f.flush()
    rows = read(path, lambda v: (str(v[0]), int(v[1]), int(v[2])), who="learner")
"""
from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Callable, TextIO, TypeVar

log = logging.getLogger(__name__)

T = TypeVar("T")


def open_append(path: Path, *, who: str) -> TextIO:
    """``path`` opened for appending, a torn last line (no newline: a crash mid-write) cut first and logged."""
    path = Path(path)
    if path.exists():
        data = path.read_bytes()
        end = data.rfind(b"\n") + 1
        if end < len(data):
            log.warning("%s: %s ended in a torn line (a crash mid-write); cut %d bytes", who, path, len(data) - end)
            with open(path, "r+b") as f:
                f.truncate(end)
    return open(path, "a")


def read(path: Path, parse: Callable[[object], T], *, who: str) -> list[T]:
    """``parse`` of each line's JSON value; a line that does not parse (ValueError, TypeError) is skipped, logged."""
    try:
        lines = Path(path).read_text().splitlines()
    except FileNotFoundError:
        return []
    out = []
    for number, line in enumerate(lines, 1):
        try:
            out.append(parse(json.loads(line)))
        except (ValueError, TypeError):
            log.warning("%s: %s line %d unreadable (a torn write); skipped", who, path, number)
    return out
