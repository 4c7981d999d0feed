"""The per-batch delivery account of a run: what each rig sent against the learner's ledger, and where a lost
batch went missing (published by the labeller and not stored, or never labelled)."""
from __future__ import annotations

from deploy.delivery import account
from labeler.journal import Entry, Journal
from learner.resume import Ledger


def _run(tmp_path, stored: dict[str, list[int]], published: dict[str, list[int]]):
    ledger = Ledger(tmp_path / "data")
    for rig, numbers in stored.items():
        for seq in numbers:
            ledger.append(rig, seq, 1)
    ledger.close()
    journal = Journal(tmp_path / "labeler")
    for rig, numbers in published.items():
        for seq in numbers:
            journal.append(Entry(rig, seq, 1, 0, 0, 1, 0.01))
    journal.close()
    return tmp_path


def test_a_run_that_stored_everything_loses_nothing(tmp_path):
    run = _run(tmp_path, {"rig-0": [0, 1, 2]}, {"rig-0": [0, 1, 2]})
    d = account(run, {"rig-0": 3})
    assert d["batches_lost"] == 0 and d["rigs"]["rig-0"] == {"sent": 3, "stored": 3, "lost": 0}


def test_a_lost_batch_is_named_and_told_apart_by_whether_the_labeller_published_it(tmp_path):
    run = _run(tmp_path, {"rig-0": [0, 2], "rig-1": [0, 1]}, {"rig-0": [0, 1, 2, 3], "rig-1": [0, 1]})
    d = account(run, {"rig-0": 5, "rig-1": 2})
    assert d["batches_lost"] == 3 and d["batches_sent"] == 7 and d["batches_stored"] == 4
    assert d["rigs"]["rig-0"] == {"sent": 5, "stored": 2, "lost": 3, "missing": [1, 3, 4], "published": 2}
    assert "missing" not in d["rigs"]["rig-1"]


def test_a_killed_rig_sent_at_least_one_past_its_highest_stored_number(tmp_path):
    run = _run(tmp_path, {"rig-0": [0, 1, 5]}, {})
    d = account(run, {"rig-0": 2})  # its last report came before it died
    assert d["rigs"]["rig-0"] == {"sent": 6, "stored": 3, "lost": 3, "missing": [2, 3, 4], "published": 0}
