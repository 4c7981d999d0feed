"""The planner, the filter and the baseline are built from the nominal model, never the rig's truth."""
from __future__ import annotations

import dataclasses

import numpy as np

from actors.sim import presets
from actors.sim.rig import SimRig
from common.dynamics import PlateModel
from common.roles import StepContext
from deploy import controllers


def _options(name: str = "mpc") -> controllers.ControllerOptions:
    return controllers.ControllerOptions(name=name, mpc_timing="ideal")


def test_the_expert_keeps_the_nominal_model_while_the_rig_runs_its_true_one(test_board):
    cfg = dataclasses.replace(presets.REAL, mismatch_damping=0.9, mismatch_gain=0.5, mismatch_rolling_resistance=0.9)
    rig = SimRig(test_board, cfg)
    policy = controllers.make(_options(), test_board, cfg)
    obs = rig.reset(4)
    policy.reset(4)
    truth = rig.truth.model
    assert not np.allclose(truth.damping, cfg.model.damping) and not np.allclose(truth.rolling_factor, cfg.model.rolling_factor)
    for _ in range(20):
        obs = rig.step(policy.act(obs.estimate[0], StepContext(obs.step, int(obs.waypoint[0]), 4)))
    nominal = PlateModel()
    for model in (policy.expert.model, policy.expert.nmpc.problem.model, policy.expert.lmpc.mpc.model, policy.tracker.mpc.model):
        assert model == nominal and model is cfg.model
    assert rig.physics.model is truth and rig.physics.model != nominal


def test_the_expert_labels_the_same_whatever_the_rig_s_true_parameters(test_board):
    """Built for the nominal rig or for one with a large mismatch, the expert answers alike:
    nothing of the truth reaches it."""
    state = np.zeros(6)
    state[:2] = test_board.waypoints[0] + [0.004, -0.002]
    state[2:4] = [0.02, -0.01]
    labels = []
    for cfg in (presets.NOMINAL, dataclasses.replace(presets.REAL, mismatch_gain=0.5, tilt_offset_deg=2.0)):
        rig = SimRig(test_board, cfg)
        rig.reset(0)
        policy = controllers.make(_options(), test_board, cfg)
        labels.append(policy.expert.label(state, StepContext(0, 0, 0)))
    np.testing.assert_allclose(labels[0].commands, labels[1].commands, rtol=0, atol=1e-12)
    np.testing.assert_allclose(labels[0].plan_states, labels[1].plan_states, rtol=0, atol=1e-12)


def test_the_filter_and_the_baseline_use_the_nominal_model(test_board):
    cfg = presets.REAL
    rig = SimRig(test_board, cfg)
    rig.reset(2)
    nominal = SimRig(test_board, presets.NOMINAL)
    np.testing.assert_array_equal(rig.kalman.a, nominal.kalman.a)
    np.testing.assert_array_equal(rig.kalman.gains, nominal.kalman.gains)
    baseline = controllers.make(_options("baseline"), test_board, cfg)
    assert baseline.model == PlateModel()


def test_the_mpc_and_the_labeller_plan_with_the_expert_they_are_given(test_board):
    """``--expert-config``: the closed-loop MPC and the labeller of that name are built with the settings given
    (here a shorter horizon), not the default expert's, which is built without one."""
    from labeler.config import ExpertConfig, NmpcConfig, online
    from labeler.expert import resolved

    cfg = presets.REAL
    expert = ExpertConfig(nmpc=NmpcConfig(horizon=30), retry_cold=False)
    options = dataclasses.replace(_options(), mpc_expert=expert)
    policy = controllers.make(options, test_board, cfg)
    labeller = controllers.make_labeller(options, test_board, cfg)
    for built in (policy.expert, labeller):
        assert built.config == expert and built.nmpc.config.horizon == 30
    default = controllers.make(_options(), test_board, cfg).expert.config
    assert default == resolved(online()) and default.nmpc.blasfeo in ("casadi", "haswell")
