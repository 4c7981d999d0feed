"""What reached the learner's store, checked batch by batch against what the rigs numbered and sent.

Every rig (one per actor process: ``rig-0``, after a restart ``rig-0.1``, ...) numbers its state batches 0, 1,
2, ... as it sends them (``actor/batches_sent``). The learner writes each stored batch's number into its ledger
(:mod:`learner.resume`). A number sent that the ledger lacks is a batch lost; one the ledger lists twice, or a
state id the shards hold twice, is stored twice. Unlike the summary's totals this holds across processes that
were killed (their last words never came): what a killed rig sent is at least what its last report said, and at
least one past the highest number stored of it.

A lost batch is told apart by where it went missing: one the labeller's journal (:mod:`labeler.journal`) lists
was labelled and published but never stored (``published``), the others never reached a labeller or were never
answered; each rig names its first lost numbers (``missing``).
"""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from common.files import dataset
from labeler import journal
from learner.resume import read_ledger

MISSING_LISTED = 10
"""Lost batch numbers a rig's row names (the first ones)."""


def account(run_dir: Path, batches_sent: dict[str, int]) -> dict:
    """Per-batch delivery of a run: ``batches_sent`` is rig -> batches it reported numbered and sent."""
    data_dir = Path(run_dir) / "data"
    ledger = read_ledger(data_dir)
    stored: dict[str, set[int]] = defaultdict(set)
    listed_twice = 0
    rows = 0
    for rig, seq, n in ledger:
        if seq in stored[rig]:
            listed_twice += 1
        stored[rig].add(seq)
        rows += n
    published: dict[str, set[int]] = defaultdict(set)
    for entry in journal.read(Path(run_dir) / "labeler" / journal.FILE):
        published[entry.rig].add(entry.seq)
    rigs = {}
    lost = 0
    for rig in sorted(set(batches_sent) | set(stored)):
        highest = max(stored[rig]) + 1 if stored[rig] else 0
        sent = max(int(batches_sent.get(rig, 0)), highest)
        missing = sorted(set(range(sent)) - stored[rig])
        lost += len(missing)
        rigs[rig] = {"sent": sent, "stored": len(stored[rig]), "lost": len(missing)}
        if missing:
            rigs[rig].update(missing=missing[:MISSING_LISTED], published=len(published[rig] & set(missing)))
    paths = sorted(data_dir.glob(f"*{dataset.SUFFIX}")) if data_dir.exists() else []
    twice_rows = 0
    shard_rows = 0
    if paths:
        samples = dataset.read(paths)
        shard_rows = len(samples)
        keys = np.stack([samples.episode.astype(np.int64), samples.state_id.astype(np.int64)], axis=1)
        twice_rows = int(len(keys) - len(np.unique(keys, axis=0)))
    return {
        "batches_sent": sum(r["sent"] for r in rigs.values()),
        "batches_stored": sum(r["stored"] for r in rigs.values()),
        "batches_lost": lost,
        "batches_stored_twice": listed_twice,
        "rows_in_ledger": rows,
        "rows_in_shards": shard_rows,
        "states_stored_twice": twice_rows,
        "rigs": rigs,
    }
