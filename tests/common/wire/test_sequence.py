"""Batch numbers per rig: each batch taken once, late and overtaken ones taken, the missing counted, memory bounded."""
from __future__ import annotations

from common.wire.sequence import MAX_MISSING, BatchNumbers


def test_each_number_is_taken_once_in_any_order():
    numbers = BatchNumbers()
    assert [numbers.first("rig-0", s) for s in (0, 2, 1, 1, 2, 0)] == [True, True, True, False, False, False]
    assert numbers.missing == 0
    assert numbers.first("rig-1", 0)  # every rig numbers its own


def test_numbers_below_the_highest_not_come_are_missing_until_they_come():
    numbers = BatchNumbers()
    numbers.first("rig-0", 0)
    numbers.first("rig-0", 5)
    assert numbers.missing == 4
    assert numbers.first("rig-0", 3)
    assert numbers.missing == 3


def test_a_huge_jump_is_counted_without_remembering_each_number():
    numbers = BatchNumbers()
    numbers.first("rig-0", 0)
    assert numbers.first("rig-0", 10**15)  # a valid batch number (the schema sets no maximum): no 10**15-set
    assert numbers.missing == 10**15 - 1
    assert len(numbers._missing["rig-0"]) == MAX_MISSING
    assert numbers.first("rig-0", 10**15 - 1)  # one of the newest missing still comes
    assert not numbers.first("rig-0", 10**15)
