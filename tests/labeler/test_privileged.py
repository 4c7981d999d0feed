"""The privileged MPC reads the episode's truth at each reset, builds an expert only for a new true model, and
hands every state on with the board's lean added to its tilt; as a labeller it does the same per episode and names
its own teacher."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from common import teachers
from common.dynamics import PlateModel
from common.roles import Label, StepContext
from labeler.config import ExpertConfig
from labeler.expert import settings
from labeler.privileged import Privilege, PrivilegedLabeller, PrivilegedMpc


class _Recorder:
    """An MpcPolicy's surface that records what it is given."""

    def __init__(self, model: PlateModel):
        self.expert = SimpleNamespace(model=model)
        self.states: list[np.ndarray] = []
        self.resets: list[int] = []

    def use_expert(self, expert) -> None:
        self.expert = expert

    def reset(self, seed: int) -> None:
        self.resets.append(seed)

    def act(self, state, context):
        self.states.append(np.array(state))
        return np.zeros(2)

    def describe(self) -> dict:
        return {}


def _privileged(episodes: list[Privilege]):
    told = iter(episodes)
    built: list[PlateModel] = []

    def expert(model):
        built.append(model)
        return SimpleNamespace(model=model)

    return PrivilegedMpc(_Recorder(PlateModel()), truth=lambda: next(told), expert=expert), built


def test_each_reset_plans_with_the_episode_s_true_model_built_once_per_model():
    damp, slip = PlateModel(damping=0.31), PlateModel(rolling_factor=0.7)
    policy, built = _privileged([Privilege(damp, np.zeros(2)), Privilege(damp, np.zeros(2)),
                                 Privilege(slip, np.zeros(2)), Privilege(PlateModel(), np.zeros(2))])
    for seed, model in zip(range(4), (damp, damp, slip, PlateModel())):
        policy.reset(seed)
        assert policy.model == model and policy.policy.resets[-1] == seed
    assert built == [damp, slip, PlateModel()]  # the same model twice is built once
    assert policy.describe()["privileged"]["experts_built"] == 3


def test_every_state_is_handed_on_with_the_lean_added_to_its_tilt():
    lean = np.array([0.003, -0.002])
    policy, _ = _privileged([Privilege(PlateModel(), lean), Privilege(PlateModel(), np.zeros(2))])
    policy.reset(0)
    state = np.array([0.01, -0.02, 0.1, 0.2, 0.05, -0.04])
    given = state.copy()
    policy.act(given, StepContext(0, 0, 0))
    np.testing.assert_array_equal(policy.policy.states[-1], state + [0, 0, 0, 0, *lean])
    np.testing.assert_array_equal(given, state)  # the caller's estimate is left as it was
    policy.reset(1)
    policy.act(state, StepContext(0, 0, 1))
    np.testing.assert_array_equal(policy.policy.states[-1], state)


@pytest.mark.parametrize("lean", [np.zeros(3), np.array([np.nan, 0.0])])
def test_a_lean_that_is_not_two_finite_angles_is_refused(lean):
    policy, _ = _privileged([Privilege(PlateModel(), lean)])
    with pytest.raises(ValueError, match="two finite angles"):
        policy.reset(0)


class _Labels:
    """An expert's labelling surface that records the states it labels (its commands are the state's tilt)."""

    def __init__(self, model: PlateModel):
        self.model, self.config, self.dt = model, ExpertConfig(), 1 / 55
        self.states: list[np.ndarray] = []
        self.forgotten = 0

    def label(self, state, context):
        self.states.append(np.array(state))
        return Label(commands=np.array(state[4:6]), solver="nmpc", status="ok", solve_ms=1.0, iterations=1, warm=False,
                     nmpc_ms=1.0)

    def forget(self):
        self.forgotten += 1


def test_the_privileged_labeller_reads_each_episode_s_truth_after_forget_and_names_another_teacher():
    damp, lean = PlateModel(damping=0.31), np.array([0.003, -0.002])
    told = iter([Privilege(damp, lean), Privilege(PlateModel(), np.zeros(2))])
    built: list[PlateModel] = []

    def build(model):
        built.append(model)
        return _Labels(model)

    labeller = PrivilegedLabeller(_Labels(PlateModel()), truth=lambda: next(told), build=build)
    state = np.array([0.01, -0.02, 0.1, 0.2, 0.05, -0.04])
    labeller.forget()
    first = labeller.label(state, StepContext(0, 0, 0))
    labeller.label(state, StepContext(1, 0, 0))  # the same episode: the truth is not read again
    assert built == [damp] and labeller.expert.model == damp
    np.testing.assert_allclose(first.commands, state[4:6] + lean)  # the expert saw the board's true tilt
    labeller.forget()
    labeller.label(state, StepContext(0, 0, 1))
    assert built == [damp, PlateModel()]
    np.testing.assert_array_equal(labeller.expert.states[-1], state)  # no lean in the second episode
    nominal = teachers.name(teachers.MPC, settings(ExpertConfig(), PlateModel(), 1 / 55))
    assert labeller.teacher.startswith("mpc-privileged@") and labeller.teacher.split("@")[1] == nominal.split("@")[1]
