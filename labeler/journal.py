"""The labeller service's journal: one line per labelled batch it published, so its totals span its restarts.

A labeller service killed and started again (``labyrinth dagger`` restarts it) labels the batches the actors'
recovery caches still hold, some of which the dead one had answered. With a journal
(``RUN_DIR/labeler/labelled.jsonl``) it knows which: it counts each batch once across incarnations (its
``labelled``, ``failed``, ``fallback``, ``warm`` and ``busy_s``), and counts as gaps only the numbers that no
incarnation has seen. The line is written, flushed, before the labels go out; a line torn by the kill is
cut before the next incarnation appends, and skipped when read (:mod:`common.files.jsonlines`).

::

    journal = Journal(run_dir / "labeler")
    journal.totals        # what earlier incarnations labelled, counted once per batch
    journal.first(rig, seq)  # True unless some incarnation journaled the batch already
    journal.append(Entry(...))
"""
from __future__ import annotations

import json
import logging
from dataclasses import astuple, dataclass, fields
from pathlib import Path

from common.files import jsonlines

log = logging.getLogger(__name__)

FILE = "labelled.jsonl"


@dataclass(frozen=True)
class Entry:
    """One labelled batch as it was published."""

    rig: str
    seq: int
    rows: int
    failed: int
    fallback: int
    warm: int
    busy_s: float


class Journal:
    """The append-only journal of one run's labeller service."""

    def __init__(self, folder: Path):
        self.path = Path(folder) / FILE
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.entries: dict[tuple[str, int], Entry] = {(e.rig, e.seq): e for e in read(self.path)}
        """(rig, seq) -> the first entry of each batch, earlier incarnations' included."""
        self._file = jsonlines.open_append(self.path, who="labeler")

    def first(self, rig: str, seq: int) -> bool:
        """Whether no incarnation has journaled this batch yet."""
        return (rig, seq) not in self.entries

    def append(self, entry: Entry) -> None:
        self.entries.setdefault((entry.rig, entry.seq), entry)
        self._file.write(json.dumps(list(astuple(entry))) + "\n")
        self._file.flush()

    @property
    def totals(self) -> dict[str, float]:
        """Rows, failed, fallback, warm and busy_s summed over the batches journaled, each batch once."""
        out = {f.name: 0.0 for f in fields(Entry) if f.name not in ("rig", "seq")}
        for entry in self.entries.values():
            for name in out:
                out[name] += getattr(entry, name)
        return out

    def close(self) -> None:
        self._file.close()


def read(path: Path) -> list[Entry]:
    """Every entry of the journal at ``path``; a torn or unreadable line is skipped (logged)."""
    return jsonlines.read(path, _entry, who="labeler")


def _entry(value) -> Entry:
    rig, seq, rows, failed, fallback, warm, busy_s = value
    return Entry(str(rig), int(seq), int(rows), int(failed), int(fallback), int(warm), float(busy_s))
