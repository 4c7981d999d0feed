"""Collection: the labeller labels exactly the states the driver visits, each row with its provenance."""
from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
import pytest

from actors.baseline import BaselineController
from actors.collect import REFUSED, ControllerLabeller, collect
from actors.sim.rig import SimRig
from actors.sim.config import RigConfig
from common.files import dataset
from common.files.dataset import ShardWriter, episode_id, episode_seed
from common.roles import Controller, StateRefused, StepContext
from labeler.config import ExpertConfig
from labeler.expert import Expert


class _Spy:
    """A labeller that records exactly what it was asked, and answers through ``inner``."""

    def __init__(self, inner):
        self.inner, self.asked = inner, []
        self.teacher = inner.teacher

    def label(self, state, context):
        self.asked.append((state.copy(), context))
        return self.inner.label(state, context)

    def forget(self):
        self.inner.forget()


def _expert(board, rig):
    # 4 iterations: enough for most warm starts, too few for cold ones, so both solvers answer.
    base = ExpertConfig()
    return Expert(board, rig.model, replace(base, nmpc=replace(base.nmpc, max_iter=4)), dt=rig.dt)


@pytest.mark.slow  # the second lane: keeps the default run near 3 minutes
def test_the_mpc_labeller_stores_the_experts_label_of_exactly_each_visited_state(test_board, tmp_path):
    rig_cfg = RigConfig(timeout_s=2.0)
    spy = _Spy(_expert(test_board, rig_cfg))
    driver = BaselineController(test_board, rig_cfg.model)  # another driver: labels are not its commands
    with ShardWriter(tmp_path, meta={"board": "test"}) as writer:
        stats = collect(SimRig(test_board, rig_cfg), driver=driver, labeller=spy, seeds=[4, 5], writer=writer, run="r1")
    rows = dataset.read([tmp_path])
    assert len(rows) == len(spy.asked) == stats.samples == 2 * 110
    assert set(rows.solver_names()) == {"nmpc", "lmpc"} and stats.labels == {
        name: int((rows.solver_names() == name).sum()) for name in ("nmpc", "lmpc")}
    # The stored state is the one the labeller was given, in the episode and step it names.
    np.testing.assert_array_equal(rows.states, np.array([s for s, _ in spy.asked], np.float32))
    assert list(rows.episode) == [c.episode for _, c in spy.asked]
    assert list(rows.step) == [c.step for _, c in spy.asked]
    assert list(rows.waypoint) == [c.waypoint for _, c in spy.asked]
    assert {episode_seed(e) for e in rows.episode} == {4, 5} and episode_id("r1", 4) in rows.episode
    # A fresh expert asked the same states in the same contexts gives the stored labels and provenance.
    fresh = _expert(test_board, rig_cfg)
    driven = []
    for i, (state, context) in enumerate(spy.asked):
        if context.step == 0:
            fresh.forget()
        label = fresh.label(state, context)
        np.testing.assert_allclose(rows.commands[i], label.commands.astype(np.float32), rtol=0, atol=1e-7)
        assert (rows.solver_names()[i], rows.statuses[rows.status[i]], bool(rows.warm[i])) == (label.solver, label.status, label.warm)
        assert rows.solve_ms[i] > 0
        driven.append(driver.act(state, context))
    assert rows.warm.sum() > 0 and (~rows.warm).sum() >= 2  # each episode starts cold, then warm
    assert np.abs(rows.commands - np.array(driven)).max() > 0.1  # the expert's labels, not the driver's commands


def test_a_controller_labels_its_own_states_as_before(test_board, tmp_path):
    baseline = BaselineController(test_board)
    rig = SimRig(test_board, RigConfig(timeout_s=1.0))
    with ShardWriter(tmp_path) as writer:
        collect(rig, driver=baseline, labeller=ControllerLabeller(baseline), seeds=[0], writer=writer, run="a")
    rows = dataset.read([tmp_path])
    states = rows.states.astype(float)
    expected = np.array([baseline.act(s, StepContext(int(k), 0)) for s, k in zip(states, rows.step)])
    np.testing.assert_allclose(rows.commands, expected, atol=1e-5)
    assert set(rows.solver_names()) == {"baseline"} and {rows.statuses[k] for k in rows.status} == {"ok"}


def test_two_runs_into_one_dataset_keep_their_episodes_apart(test_board, tmp_path):
    baseline = BaselineController(test_board)
    rig = SimRig(test_board, RigConfig(timeout_s=0.5))
    for run in ("first", "second"):
        with ShardWriter(tmp_path) as writer:
            collect(rig, driver=baseline, labeller=ControllerLabeller(baseline), seeds=[0, 1], writer=writer, run=run)
    rows = dataset.read([tmp_path])
    assert len(np.unique(rows.episode)) == 4  # the same seeds, four episodes
    assert sorted({episode_seed(e) for e in rows.episode}) == [0, 1]


class _Refusing:
    """Refuses every state right of x = 0, labels the others with zeros."""

    teacher = "controller:refusing"

    def label(self, state, context):
        if state[0] > -0.05:
            raise StateRefused(f"refused: x = {state[0]:.4f}")
        return ControllerLabeller(_Zero()).label(state, context)

    def forget(self):
        pass


class _Zero(Controller):
    """Always holds the board."""

    name = "zero"

    def act(self, state, context):
        return np.zeros(2)


def test_refused_states_are_kept_unlabelled_and_reported(test_board, tmp_path, caplog):
    driver = BaselineController(test_board)
    with caplog.at_level(logging.WARNING), ShardWriter(tmp_path) as writer:
        collect(SimRig(test_board, RigConfig(timeout_s=4.0)), driver=driver, labeller=_Refusing(), seeds=[0],
                writer=writer, run="r")
    rows = dataset.read([tmp_path])
    refused = rows.states[:, 0] > -0.05
    assert refused.any() and (~refused).any()
    assert set(rows.solver_names()[refused]) == {"none"} and {rows.statuses[k] for k in rows.status[refused]} == {REFUSED}
    assert np.isnan(rows.commands[refused]).all() and not rows.trainable[refused].any()
    assert rows.trainable[~refused].all()
    assert f"refused {int(refused.sum())} state(s)" in caplog.text and "refused: x = " in caplog.text


def test_negative_noise_is_refused(test_board, tmp_path):
    baseline = BaselineController(test_board)
    with pytest.raises(ValueError, match="noise -0.1 must be >= 0"):
        collect(SimRig(test_board), driver=baseline, labeller=ControllerLabeller(baseline), seeds=[0],
                writer=ShardWriter(tmp_path), run="r", noise=-0.1)
