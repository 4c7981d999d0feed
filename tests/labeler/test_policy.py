"""The expert in closed loop on the simulated rig, in both timing modes."""
from __future__ import annotations

import numpy as np
import pytest

from actors.sim.rig import SimRig
from common.dynamics import PlateModel
from common.roles import NMPC, Label, StepContext
from labeler.condensed import QpResult
from labeler.config import ExpertConfig
from labeler.policy import MpcPolicy
from tests.labeler.conftest import DT


class _Expert:
    """Plans that take ``solve_ms`` each; plan i commands ``100 i + stage`` at every stage."""

    def __init__(self, solve_ms: float):
        self.dt, self.model, self.config = DT, PlateModel(), ExpertConfig()
        self.solve_ms = solve_ms
        self.planned_at: list[int] = []

    def forget(self):
        pass

    def plan(self, state, context):
        i = len(self.planned_at)
        self.planned_at.append(context.step)
        commands = np.repeat((100.0 * i + np.arange(100))[:, None], 2, axis=1)
        return Label(commands=commands[0], solver=NMPC, status="ok", solve_ms=self.solve_ms, iterations=3,
                     warm=False, nmpc_ms=self.solve_ms, plan_states=np.zeros((101, 6)), plan_commands=commands)


class _Tracker:
    """Answers with the plan's command at the stage asked for, after ``solve_ms`` each (in turn)."""

    def __init__(self, solve_ms: list[float]):
        self.solve_ms = list(solve_ms)
        self.stages: list[int] = []

    def track(self, state, states, commands, stage):
        self.stages.append(stage)
        return QpResult(success=True, status="ok", iterations=1, solve_ms=self.solve_ms.pop(0),
                        commands=commands[stage:stage + 1], states=states[:2])


def _run(timing, plan_ms, track_ms, steps):
    expert, tracker = _Expert(plan_ms), _Tracker(track_ms)
    policy = MpcPolicy(expert, timing=timing)
    policy.tracker = tracker
    policy.reset(0)
    applied = [policy.act(np.zeros(6), StepContext(k, 0, 0))[0] for k in range(steps)]
    return np.array(applied), expert.planned_at, tracker.stages


def test_realistic_mode_waits_ceil_solve_over_dt_steps_for_a_plan():
    # A plan that takes 2.5 periods is used from the 3rd step after its state on, and
    # the next plan starts from the state of the step at which the previous one arrived.
    period_ms = DT * 1e3
    applied, planned_at, stages = _run("realistic", 2.5 * period_ms, [0.0] * 10, 10)
    np.testing.assert_array_equal(applied[:3], 0.0)  # no plan yet: the level hold
    assert planned_at == [0, 3, 6, 9]
    assert stages == [3, 4, 5, 3, 4, 5, 3]  # each plan tracked from the stage of the current step
    np.testing.assert_array_equal(applied[3:], [3, 4, 5, 103, 104, 105, 203])


def test_realistic_mode_blends_a_late_command_over_the_period():
    # A tracker command that takes a fraction f of the period reaches the rig for (1 - f) of
    # it: the rig sees f * previous + (1 - f) * new; one later than the period holds the old.
    period_ms = DT * 1e3
    applied, _, _ = _run("realistic", 0.5 * period_ms, [0.5 * period_ms, 0.25 * period_ms, 2.0 * period_ms], 4)
    assert applied[0] == 0.0  # the plan (half a period) is not ready at its own step
    np.testing.assert_allclose(applied[1:], [0.5 * 0 + 0.5 * 1, 0.25 * 1 + 0.75 * 101, 101.0])


def test_ideal_mode_plans_every_step_and_applies_at_once():
    period_ms = DT * 1e3
    applied, planned_at, stages = _run("ideal", 3 * period_ms, [period_ms] * 4, 4)
    assert planned_at == [0, 1, 2, 3] and stages == [0, 0, 0, 0]
    np.testing.assert_array_equal(applied, [0, 100, 200, 300])


def test_realistic_mode_uses_a_plan_only_after_its_solve_time(test_expert):
    policy = MpcPolicy(test_expert, timing="realistic")
    policy.reset(0)
    state = np.zeros(6)
    state[:2] = test_expert.layout.waypoints[0]
    u = policy.act(state, StepContext(0, 0, 0))
    # The first plan is still being computed: nothing to track, the level hold is sent.
    np.testing.assert_array_equal(u, np.zeros(2))
    assert policy.describe()["timing"] == "realistic"


def test_ideal_mode_acts_at_once(test_expert):
    policy = MpcPolicy(test_expert, timing="ideal")
    policy.reset(0)
    state = np.zeros(6)
    state[:2] = test_expert.layout.waypoints[0]
    assert np.any(policy.act(state, StepContext(0, 0, 0)) != 0)


@pytest.mark.parametrize("timing", ["ideal", "realistic"])
def test_closed_loop_makes_progress_without_falling(test_expert, test_board, timing):
    rig = SimRig(test_board)
    policy = MpcPolicy(test_expert, timing=timing)
    obs = rig.reset(3)
    policy.reset(3)
    while obs.running[0] and obs.step < 150:
        obs = rig.step(policy.act(obs.estimate[0], StepContext(obs.step, int(obs.waypoint[0]), 3)))
    assert str(obs.status[0]) in ("running", "goal")
    assert rig.true_progress(0).fraction > 0.1
    assert policy.describe()["plans"]["failed"] == 0


def test_unknown_timing_mode_is_refused(test_expert):
    with pytest.raises(ValueError, match="timing"):
        MpcPolicy(test_expert, timing="fast")


@pytest.mark.slow
@pytest.mark.parametrize("timing", ["realistic", "ideal"])
def test_mpc_drives_the_ball_to_the_goal_on_test(test_expert, test_board, timing):
    """The expert in closed loop reaches the goal on the small board, default rig, seeded runs."""
    from actors.episode import run_episode

    rig = SimRig(test_board)
    policy = MpcPolicy(test_expert, timing=timing)
    for seed in (0, 1):
        result = run_episode(rig, policy, seed)
        assert result.status == "goal", f"seed {seed}: {result.status} at waypoint {result.last_waypoint}"
        assert result.time_s < 12.0  # measured 8.1-8.4 s; the baseline needs 15 s on this board
    assert policy.describe()["plans"]["failed"] == 0
