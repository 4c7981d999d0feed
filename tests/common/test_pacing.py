import pytest

from common.pacing import Pacer


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_ticks_on_time_are_one_period_apart():
    clock = Clock()
    pacer = Pacer(0.02, clock)
    deadlines = []
    for _ in range(3):
        deadlines.append(pacer.next())
        clock.t = deadlines[-1]  # the loop waited until the deadline
    assert deadlines == pytest.approx([100.02, 100.04, 100.06]) and pacer.late == 0


def test_a_late_tick_is_not_made_up_for():
    """Held up for five periods, the loop takes one step at once, then goes on a period at a time from then:
    no burst of catch-up steps (on a rig, a burst of commands)."""
    clock = Clock()
    pacer = Pacer(0.02, clock)
    clock.t += 0.1
    assert pacer.next() is None and pacer.late == 1
    assert pacer.next() == pytest.approx(100.12)  # one period after the late tick, not 100.04


def test_a_period_must_be_positive():
    with pytest.raises(ValueError, match="positive"):
        Pacer(0.0)
