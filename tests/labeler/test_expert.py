"""The expert's fallback order, its failure report and its refusal of bad states."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from labeler.config import ExpertConfig
from common.roles import LMPC, NMPC, NONE, StepContext
from labeler.expert import Expert, StateError
from tests.labeler.conftest import DT


def _at(waypoint, episode=-1, step=0):
    return StepContext(step=step, waypoint=waypoint, episode=episode)


def _state(layout, waypoint=1):
    s = np.zeros(6)
    s[:2] = layout.waypoints[waypoint]
    return s


def test_label_comes_from_the_nmpc(test_expert, test_board):
    label = test_expert.label(_state(test_board), _at(1))
    assert label.ok and label.solver == NMPC and label.status == "ok"
    assert label.commands.shape == (2,) and np.all(np.isfinite(label.commands))
    assert label.iterations > 0 and label.solve_ms > 0


def test_fallback_taken_when_the_nmpc_fails(test_board):
    base = ExpertConfig()
    expert = Expert(test_board, dt=DT, config=replace(base, nmpc=replace(base.nmpc, max_iter=1)))
    label = expert.label(_state(test_board), _at(1))
    assert label.ok
    assert label.solver == LMPC
    assert "nmpc cold" in label.status
    assert np.all(np.abs(label.commands) <= expert.model.rate_max + 1e-9)


def test_double_failure_is_reported_without_commands(test_board):
    base = ExpertConfig()
    config = replace(base, nmpc=replace(base.nmpc, max_iter=1), lmpc=replace(base.lmpc, time_limit_s=0.0))
    label = Expert(test_board, dt=DT, config=config).label(_state(test_board), _at(1))
    assert not label.ok
    assert label.commands is None
    assert label.solver == NONE
    assert "nmpc" in label.status and "lmpc" in label.status


def test_warm_start_only_for_the_next_state_of_the_same_episode(test_expert, test_board):
    s = _state(test_board, 2)
    test_expert.forget()
    assert not test_expert.label(s, _at(2, episode=7, step=0)).warm
    assert test_expert.label(s, _at(2, episode=7, step=1)).warm
    assert not test_expert.label(s, _at(2, episode=8, step=2)).warm  # another episode
    assert not test_expert.label(s, _at(2, episode=8, step=2)).warm  # same step again
    assert not test_expert.label(s, _at(2, episode=8, step=50)).warm  # too far ahead


@pytest.mark.parametrize(
    "state, hint",
    [
        (np.array([0.0, np.nan, 0, 0, 0, 0]), "non-finite"),
        (np.array([0.0, 0.0, np.inf, 0, 0, 0]), "non-finite"),
        (np.array([0.5, 0.0, 0, 0, 0, 0]), "off the board"),
        (np.array([0.0, -0.2, 0, 0, 0, 0]), "off the board"),
        (np.zeros(4), "shape"),
    ],
)
def test_bad_states_are_refused(test_expert, state, hint):
    with pytest.raises(StateError, match=hint):
        test_expert.label(state, _at(0))


def test_waypoint_out_of_range_is_refused(test_expert, test_board):
    with pytest.raises(StateError, match="waypoint"):
        test_expert.label(_state(test_board), _at(len(test_board.waypoints)))


def test_an_estimate_just_past_the_border_is_still_labelled(test_expert, test_board):
    # A ball pressed against the border reads slightly outside (the filter knows no walls).
    state = np.array([test_board.half_extent[0] + 0.002, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert test_expert.label(state, _at(0)).ok


def test_without_the_time_shift_a_neighbours_plan_is_reused_as_it_is(test_board):
    # The same state twice: reused unshifted, the previous plan is the answer; shifted by a stage, it is not.
    unshifted = Expert(test_board, dt=DT, config=replace(ExpertConfig(), warm_shift=False))
    shifted = Expert(test_board, dt=DT)
    s = _state(test_board, 3)
    s[2:4] = 0.04
    for expert in (unshifted, shifted):
        expert.label(s, _at(3, episode=1, step=0))
    again = unshifted.label(s, _at(3, episode=1, step=1))
    later = shifted.label(s, _at(3, episode=1, step=1))
    assert again.warm and later.warm
    assert again.iterations <= 2 < later.iterations


def test_a_label_tracks_the_plan_made_plan_delay_steps_before_in_the_same_episode(test_expert, test_board):
    """The label is the closed-loop expert's command: the tracker from the visited state along the plan of
    two steps before; with no plan that old (episode start, another episode) the state's own plan's first."""
    assert test_expert.config.plan_delay_steps == 2
    rng = np.random.default_rng(0)
    states = [_state(test_board, 2) + np.r_[rng.normal(0, 0.002, 2), rng.normal(0, 0.02, 2), 0, 0] for _ in range(4)]
    test_expert.forget()
    first = [test_expert.label(s, _at(2, episode=3, step=k)) for k, s in enumerate(states[:2])]
    assert [l.status for l in first] == ["ok", "ok"]
    np.testing.assert_array_equal(first[0].commands, first[0].plan_commands[0])
    third = test_expert.label(states[2], _at(2, episode=3, step=2))
    assert third.ok and third.solver == NMPC and third.status == "tracked 2"
    expect = test_expert.tracker.track(states[2], first[0].plan_states, first[0].plan_commands, 2)
    np.testing.assert_array_equal(third.commands, expect.commands[0])
    assert not np.allclose(third.commands, third.plan_commands[0])  # not the fresh plan's first command
    other = test_expert.label(states[3], _at(2, episode=4, step=3))  # another episode: its own plan
    assert other.status == "ok"
    np.testing.assert_array_equal(other.commands, other.plan_commands[0])
    # The label from the plan, unchanged, is still there for the closed-loop policy.
    test_expert.forget()
    plan = test_expert.plan(states[2], _at(2, episode=3, step=2))
    np.testing.assert_array_equal(plan.commands, plan.plan_commands[0])


def test_plan_delay_zero_labels_with_the_plans_first_command(test_board):
    expert = Expert(test_board, dt=DT, config=replace(ExpertConfig(), plan_delay_steps=0))
    labels = [expert.label(_state(test_board, 2), _at(2, episode=1, step=k)) for k in range(4)]
    assert all(l.status == "ok" for l in labels)
    for l in labels:
        np.testing.assert_array_equal(l.commands, l.plan_commands[0])
    with pytest.raises(ValueError, match="plan_delay_steps"):
        Expert(test_board, dt=DT, config=replace(ExpertConfig(), plan_delay_steps=-1))


def test_the_offline_expert_labels_each_tube_state_with_its_own_plan(test_board):
    """Consecutive tube states are neighbours, not time successors: no neighbour's plan is ever tracked."""
    from labeler.config import offline

    base = offline()
    expert = Expert(test_board, dt=DT, config=replace(base, nmpc=replace(base.nmpc, compiled=False)))
    labels = [expert.label(_state(test_board, 2) + [0.001 * k, 0, 0, 0, 0, 0], _at(2, episode=5, step=k)) for k in range(4)]
    ahead = base.plan_ahead_steps
    assert ahead > 0 and base.plan_delay_steps == 0
    assert [l.status for l in labels] == [f"ok; ahead {ahead}"] * 4
    for l in labels:
        np.testing.assert_array_equal(l.commands, l.plan_commands[0])


def test_plan_ahead_labels_with_the_plan_from_the_state_the_model_predicts(test_board):
    """With no past (plan delay 0), ``plan_ahead_steps`` plans from where the model puts the ball that many periods
    later, the tilts held: a command acts on the rig only after the servos' lag."""
    from common import dynamics

    expert = Expert(test_board, dt=DT, config=replace(ExpertConfig(), plan_delay_steps=0, plan_ahead_steps=2))
    state = _state(test_board, 2) + np.r_[0.002, -0.001, 0.08, -0.05, 0.02, -0.01]
    ahead = state
    for _ in range(2):
        ahead = dynamics.rk4(lambda s, u: dynamics.derivative(s, u, expert.model), ahead, np.zeros(2), DT)
    np.testing.assert_allclose(expert.predicted(state, 2), ahead, atol=1e-12)
    assert np.linalg.norm(ahead[:2] - state[:2]) > 2e-3  # the ball moved on
    label = expert.label(state, _at(2, episode=9, step=0))
    assert label.ok and label.status == "ok; ahead 2"
    expert.forget()  # the plan from there, cold, as a fresh expert would make it
    np.testing.assert_allclose(label.commands, expert.plan(ahead, _at(2, episode=9, step=0)).commands, atol=1e-9)
    np.testing.assert_allclose(label.plan_states[0], ahead, atol=1e-9)  # the plan starts where the model says


def test_interleaved_episodes_get_the_labels_each_would_get_alone(test_expert, test_board):
    """A worker that serves a fleet labels several rigs' episodes interleaved: each keeps its own warm start and
    plans, so its labels are those of the episode labelled alone (with one memory for all, four interleaved
    rigs warm-started 0.6 % of their labels and lost their tracked labels)."""
    rng = np.random.default_rng(3)
    walks = {e: [_state(test_board, 2) + np.r_[rng.normal(0, 0.002, 2), rng.normal(0, 0.02, 2), 0, 0] for _ in range(5)]
             for e in (11, 12, 13)}
    alone = {}
    for episode, states in walks.items():
        test_expert.forget()
        alone[episode] = [test_expert.label(s, _at(2, episode=episode, step=k)) for k, s in enumerate(states)]
    test_expert.forget()
    mixed = {e: [] for e in walks}
    for k in range(5):
        for episode, states in walks.items():
            mixed[episode].append(test_expert.label(states[k], _at(2, episode=episode, step=k)))
    for episode in walks:
        assert [l.status for l in mixed[episode]] == [l.status for l in alone[episode]]
        assert [l.warm for l in mixed[episode]] == [False, True, True, True, True]
        for a, b in zip(alone[episode], mixed[episode]):
            np.testing.assert_allclose(b.commands, a.commands, atol=1e-6)


def test_a_rewound_expert_labels_a_state_again_as_it_did(test_expert, test_board):
    test_expert.forget()
    s0 = _state(test_board, 2)
    s1 = s0 + np.r_[0.001, 0.0, 0.01, 0.0, 0.0, 0.0]
    test_expert.label(s0, _at(2, episode=7, step=0))
    before = test_expert.checkpoint()
    first = test_expert.label(s1, _at(2, episode=7, step=1))  # warm from s0's plan
    again = test_expert.label(s1, _at(2, episode=7, step=1))  # s0's plan is gone, s1's is 0 steps old: cold
    test_expert.rewind(before)
    rewound = test_expert.label(s1, _at(2, episode=7, step=1))
    assert first.warm and rewound.warm and not again.warm
    np.testing.assert_array_equal(rewound.commands, first.commands)  # to the last bit
    assert rewound.iterations == first.iterations
