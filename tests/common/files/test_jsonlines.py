"""An append-only JSON-lines file keeps every line written after a crash tore its last one."""
from __future__ import annotations

import json
import logging

from common.files import jsonlines
from labeler.journal import Entry, Journal


def _pair(value):
    rig, seq = value
    return str(rig), int(seq)


def test_a_torn_last_line_is_cut_before_the_next_is_appended_and_unreadable_lines_are_skipped(tmp_path, caplog):
    path = tmp_path / "log.jsonl"
    path.write_text('["rig-0", 0]\n["rig-0", 1]\n["rig-0"')  # the writer died mid-line
    with caplog.at_level(logging.WARNING), jsonlines.open_append(path, who="test") as f:
        f.write(json.dumps(["rig-0", 2]) + "\n")
    assert "torn line" in caplog.text and "cut 8 bytes" in caplog.text
    assert jsonlines.read(path, _pair, who="test") == [("rig-0", 0), ("rig-0", 1), ("rig-0", 2)]
    path.write_text('["rig-0", 0]\n{"not": "a pair"}\n7\n["rig-0", 3]\n')
    assert jsonlines.read(path, _pair, who="test") == [("rig-0", 0), ("rig-0", 3)]
    assert jsonlines.read(tmp_path / "absent.jsonl", _pair, who="test") == []


def test_the_labeller_journal_keeps_the_first_entry_after_a_torn_one(tmp_path):
    journal = Journal(tmp_path)
    journal.append(Entry("rig-0", 0, 8, 0, 0, 8, 0.1))
    journal.close()
    with open(journal.path, "a") as f:
        f.write('["rig-0", 1, 8')  # killed mid-line
    again = Journal(tmp_path)
    again.append(Entry("rig-0", 2, 8, 0, 0, 8, 0.1))
    again.close()
    assert sorted(Journal(tmp_path).entries) == [("rig-0", 0), ("rig-0", 2)]
