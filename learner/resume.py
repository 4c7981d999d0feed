"""What a learner needs to go on after its process died: its shards, its batch ledger and its last weights.

The learner stores each labelled batch as one flushed shard frame (:class:`common.files.dataset.ShardWriter`) and then
appends the batch's number to the ledger, ``RUN_DIR/data/batches.jsonl`` (one line: rig, seq, rows). A learner
started with ``--resume`` (the supervisor restarts it so) reads them back::

    state = resume(run_dir, learner)   # the learner holds every stored pair and its newest version again
    state.numbers.first(rig, seq)      # False for a batch it had stored (a labeller's cache sends it again)

A crash between the frame and its ledger line leaves a batch stored but not in the ledger; ``recent`` (the
state ids of the last rows stored) catches its repeat, which is not stored again but writes the missing ledger
line, so that the ledger lists every batch the shards hold. A torn last frame or line (the crash mid-write) is cut.
"""
from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.files import dataset, jsonlines, modelfile
from common.files.dataset import Samples
from common.files.modelfile import PolicyWeights
from common.wire.sequence import BatchNumbers

log = logging.getLogger(__name__)

LEDGER = "batches.jsonl"
"""In the run's data directory: one line per labelled batch stored."""
RECENT_ROWS = 8192
"""Rows at the end of the shards whose state ids a resumed learner remembers (a labeller's recovery cache holds
256 batches, at most a few thousand rows)."""
_VERSION = re.compile(r"v(\d+)\.safetensors")


class Ledger:
    """The append-only list of the batches stored, flushed line by line."""

    def __init__(self, data_dir: Path):
        self.path = Path(data_dir) / LEDGER
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = jsonlines.open_append(self.path, who="learner")

    def append(self, rig: str, seq: int, rows: int) -> None:
        self._file.write(json.dumps([rig, int(seq), int(rows)]) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def read_ledger(data_dir: Path) -> list[tuple[str, int, int]]:
    """(rig, seq, rows) of every batch the ledger in ``data_dir`` lists; a torn last line is skipped."""
    return jsonlines.read(Path(data_dir) / LEDGER, _ledger_line, who="learner")


def _ledger_line(value) -> tuple[str, int, int]:
    rig, seq, rows = value
    return str(rig), int(seq), int(rows)


@dataclass
class Resumed:
    """What a resumed learner found."""

    samples: int = 0
    """Rows read back from the shards (failed labels included)."""
    version: int = 0
    """The newest weights version found (0: none yet)."""
    numbers: BatchNumbers = field(default_factory=BatchNumbers)
    recent: set = field(default_factory=set)
    """(episode, state_id) of the last RECENT_ROWS rows stored."""
    cut_bytes: int = 0
    """Torn tails cut off the shards."""


def latest_weights(run_dir: Path) -> Path | None:
    """The newest ``RUN_DIR/weights/vNNNN.safetensors``, if any."""
    found = [(int(m.group(1)), p) for p in (Path(run_dir) / "weights").glob("v*.safetensors")
             if (m := _VERSION.fullmatch(p.name))]
    return max(found)[1] if found else None


def resume(run_dir: Path, learner) -> Resumed:
    """Load ``run_dir``'s shards, ledger and newest weights into ``learner`` (a OnlineLearner); what was found."""
    run_dir = Path(run_dir)
    data_dir = run_dir / "data"
    state = Resumed()
    paths = sorted(data_dir.glob(f"*{dataset.SUFFIX}")) if data_dir.exists() else []
    for path in paths:
        state.cut_bytes += dataset.truncate_torn_tail(path)
    paths = [p for p in paths if p.exists()]
    samples: Samples | None = dataset.read(paths) if paths else None
    if samples is not None:
        state.samples = len(samples)
        tail = samples.take(np.arange(max(0, len(samples) - RECENT_ROWS), len(samples)))
        state.recent = set(zip(tail.episode.tolist(), tail.state_id.tolist()))
    ledger = read_ledger(data_dir)
    for rig, seq, _ in ledger:
        state.numbers.first(rig, seq)
    weights = latest_weights(run_dir)
    policy: PolicyWeights | None = modelfile.load(weights, board=learner.board) if weights else None
    learner.restore(samples, policy)
    state.version = learner.version
    log.info("learner: resumed %s: %d rows, %d batches in the ledger, version %d%s", run_dir, state.samples,
             len(ledger), state.version, f", {state.cut_bytes} torn bytes cut" if state.cut_bytes else "")
    return state
