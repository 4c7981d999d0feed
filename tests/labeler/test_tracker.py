"""The low-level tracker follows a plan from a given stage, and holds the end of a short one."""
from __future__ import annotations

import numpy as np

from common.dynamics import PlateModel
from labeler.config import ExpertConfig
from labeler.tracker import Tracker
from tests.labeler.conftest import DT


def _tracker() -> Tracker:
    return Tracker(PlateModel(), ExpertConfig().tracker, dt=DT)


def _linear_plan(tracker: Tracker, commands: np.ndarray, start: np.ndarray) -> np.ndarray:
    """States of the tracker's own linear model under ``commands``: a plan it can follow exactly."""
    ad, bd = tracker.mpc.ad, tracker.mpc.bd
    states = [start]
    for u in commands:
        states.append(ad @ states[-1] + bd @ u)
    return np.array(states)


def test_on_the_plan_the_tracker_gives_the_plans_command_at_that_stage():
    tracker = _tracker()
    k = np.arange(60)
    commands = np.stack([0.4 * np.sin(k / 7.0), 0.3 * np.cos(k / 5.0)], axis=1)  # within the rate limit
    plan = _linear_plan(tracker, commands, np.array([0.0, 0.0, 0.01, -0.01, 0.0, 0.0]))
    for stage in (0, 7, 30):
        result = tracker.track(plan[stage], plan, commands, stage)
        assert result.success, result.status
        # Zero tracking error is reachable, and the plan's commands are its unique optimum.
        np.testing.assert_allclose(result.commands[0], commands[stage], atol=1e-6)
        np.testing.assert_allclose(result.states[1:], plan[stage + 1 : stage + 1 + tracker.config.horizon], atol=1e-6)


def test_off_the_plan_the_tracker_steers_back_toward_it():
    tracker = _tracker()
    commands = np.zeros((40, 2))
    plan = _linear_plan(tracker, commands, np.zeros(6))  # the ball held at the centre
    result = tracker.track(np.array([-0.01, 0.0, 0.0, 0.0, 0.0, 0.0]), plan, commands, 0)
    assert result.success
    assert result.commands[0, 0] > 0  # 1 cm left of the plan: tilt to roll it right
    assert abs(result.states[-1, 0]) < 0.01


def test_a_short_plan_is_extended_by_holding_its_last_state_with_zero_commands(monkeypatch):
    tracker = _tracker()
    states = np.arange(6 * 6, dtype=float).reshape(6, 6)  # 5 stages
    commands = np.arange(5 * 2, dtype=float).reshape(5, 2) + 100
    seen = {}
    monkeypatch.setattr(tracker.mpc, "solve", lambda s, x_ref, u_ref: seen.update(x_ref=x_ref, u_ref=u_ref))
    tracker.track(np.zeros(6), states, commands, 3)
    n = tracker.config.horizon
    assert seen["x_ref"].shape == (n, 6) and seen["u_ref"].shape == (n, 2)
    np.testing.assert_array_equal(seen["x_ref"][:2], states[4:6])  # stages 4 and 5 of the plan
    np.testing.assert_array_equal(seen["x_ref"][2:], np.repeat(states[5:], n - 2, axis=0))  # then its last state
    np.testing.assert_array_equal(seen["u_ref"][:2], commands[3:5])
    np.testing.assert_array_equal(seen["u_ref"][2:], 0.0)
