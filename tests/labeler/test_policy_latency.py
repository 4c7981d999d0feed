"""The emulated expert latency of the closed-loop MPC (``--mpc-latency-ms``)."""
from __future__ import annotations

import numpy as np
import pytest

from common.roles import StepContext
from labeler.policy import MpcPolicy
from tests.actors.golden import install_fake_clocks


@pytest.fixture
def fake_clock():
    """Solve times from clocks that tick 4 ms per reading (one per module): the timing no longer depends on the machine."""
    undo = install_fake_clocks()
    yield
    undo()


def _start(policy, expert, seed=0):
    policy.reset(seed)
    state = np.zeros(6)
    state[:2] = expert.layout.waypoints[0]
    return state


def _first_plan_step(policy, expert, seed=0, limit=40) -> int:
    state = _start(policy, expert, seed)
    for step in range(limit):
        policy.act(state, StepContext(step, 0, seed))
        if policy._plan is not None:
            return step
    raise AssertionError("no plan arrived")


def test_a_constant_latency_delays_the_first_plan_by_that_much(test_expert, fake_clock):
    native = _first_plan_step(MpcPolicy(test_expert), test_expert)
    slow = MpcPolicy(test_expert, latency_ms=(100.0, 0.0))
    late = _first_plan_step(slow, test_expert)
    # The expert's fake clock reads 4 ms per plan (within one period at 55 Hz); the emulated 100 ms are
    # 5.5 periods, its solve included: the plan is used from the 6th step on.
    assert (native, late) == (1, 6)
    assert slow.extra_ms[0] == 100.0
    assert slow.describe()["emulated_latency_ms"]["mean"] == 100.0
    assert slow.describe()["plan_latency_ms"]["mean"] == 100.0  # what the plan waited: the emulated latency alone
    assert slow.describe()["solve_over_latency"] == {"plans": 0, "share": 0.0}


def _emulated_run(expert, tick_s: float) -> MpcPolicy:
    """300 steps of the emulated 46 +- 32 ms expert whose solves read ``tick_s`` each on a fake clock."""
    import labeler.expert
    import labeler.nmpc
    from tests.actors.golden import FakeClock

    saved = labeler.expert.time, labeler.nmpc.time
    labeler.expert.time, labeler.nmpc.time = FakeClock(tick_s), FakeClock(tick_s)
    try:
        p = MpcPolicy(expert, latency_ms=(46.0, 32.0))
        state = _start(p, expert, seed=5)
        for step in range(300):
            p.act(state, StepContext(step, 0, 5))
    finally:
        labeler.expert.time, labeler.nmpc.time = saved
    return p


def test_the_emulated_latency_does_not_move_with_this_machines_solve_time(test_expert):
    """Solves that read 10x slower here wait the same drawn latencies; only the count of slow solves moves."""
    fast, slow = _emulated_run(test_expert, 0.004), _emulated_run(test_expert, 0.04)
    for p in (fast, slow):
        assert p.latency_ms_log == p.extra_ms  # each plan waited its drawn latency, not solve + latency
        assert len(p.plan_ms) == len(p.extra_ms)  # every plan succeeded
        over = p.describe()["solve_over_latency"]["plans"]
        assert over == sum(1 for solve, drawn in zip(p.plan_ms, p.extra_ms) if solve > drawn)
    n = min(len(fast.extra_ms), len(slow.extra_ms))
    assert n > 50 and fast.extra_ms[:n] == slow.extra_ms[:n]  # the same draws from the episode's seed
    assert slow.describe()["solve_over_latency"]["plans"] > fast.describe()["solve_over_latency"]["plans"]


def test_drawn_latencies_are_reproducible_by_seed_with_the_given_mean_and_spread(test_expert):
    def draws(seed):
        p = MpcPolicy(test_expert, latency_ms=(46.0, 32.0))
        p.reset(seed)
        return np.array([p._extra_latency_ms() for _ in range(4000)])

    a, b, c = draws(1), draws(1), draws(2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.mean() == pytest.approx(46.0, rel=0.05)
    assert a.std() == pytest.approx(32.0, rel=0.08)
    assert a.min() > 0


def test_no_latency_draws_nothing(test_expert):
    p = MpcPolicy(test_expert)
    _first_plan_step(p, test_expert)
    assert p.extra_ms == [] and "emulated_latency_ms" not in p.describe()


@pytest.mark.parametrize("kwargs, message", [
    ({"latency_ms": (46.0, 32.0), "timing": "ideal"}, "realistic timing"),
    ({"latency_ms": (-1.0, 0.0)}, "mean >= 0"),
    ({"latency_ms": (0.0, 5.0)}, "positive mean"),
])
def test_bad_latencies_are_refused(test_expert, kwargs, message):
    with pytest.raises(ValueError, match=message):
        MpcPolicy(test_expert, **kwargs)


def test_the_cpu_clock_measures_the_solves_by_process_time(test_expert):
    p = MpcPolicy(test_expert, clock="cpu")
    _first_plan_step(p, test_expert)
    assert p.describe()["clock"] == "cpu" and 0 < p.plan_ms[0] < 1000
    with pytest.raises(ValueError, match="unknown clock"):
        MpcPolicy(test_expert, clock="sundial")
