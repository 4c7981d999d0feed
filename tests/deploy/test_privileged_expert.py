"""``mpc-privileged`` (issue 36): each episode's expert plans with that episode's drawn true ball and lean, the
nominal ``mpc`` beside it keeps the nominal model, and a rig without a truth is refused."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from actors.sim import presets
from actors.sim.rig import SimRig
from common.roles import StepContext
from deploy import controllers
from deploy.cli import main
from deploy.errors import UsageError


def _options(name: str) -> controllers.ControllerOptions:
    return controllers.ControllerOptions(name=name, mpc_timing="ideal")


def _models(policy):
    """Every model the closed-loop MPC plans or tracks with."""
    return (policy.expert.model, policy.expert.nmpc.problem.model, policy.expert.lmpc.mpc.model, policy.tracker.mpc.model)


def test_the_privileged_planner_plans_with_each_episode_s_truth_and_the_nominal_one_stays_nominal(test_board):
    cfg = presets.REAL
    rig = SimRig(test_board, cfg)
    privileged = controllers.make(_options(controllers.PRIVILEGED), test_board, cfg, truth=controllers.simulator_truth(rig))
    nominal = controllers.make(_options("mpc"), test_board, cfg, truth=controllers.simulator_truth(rig))
    state = np.zeros(6)
    state[:2] = test_board.waypoints[0] + [0.004, -0.002]
    state[2:4] = [0.02, -0.01]
    planned = []
    for seed in (4, 5):
        rig.reset(seed)  # the rig draws the truth, then the controllers reset (as run_episode does)
        privileged.reset(seed)
        nominal.reset(seed)
        drawn = rig.truth
        true = dataclasses.replace(cfg.model, **{f: float(getattr(drawn.model, f)[0, 0])
                                                 for f in ("damping", "rolling_resistance", "rolling_factor")})
        assert true != cfg.model
        for model in _models(privileged.policy):
            assert model == true
        # a new model is new code: the episode's expert runs on the virtual machine, not a compile per episode
        assert privileged.policy.expert.nmpc.library is None and not privileged.policy.expert.config.nmpc.compiled
        np.testing.assert_array_equal(privileged.lean, drawn.tilt_offset[0])
        for model in _models(nominal):
            assert model is cfg.model
        assert nominal.expert.config.nmpc.compiled  # the default expert, compiled once per machine
        planned.append((true, privileged.policy.expert.label(state, StepContext(0, 0, seed)).commands))
    (first, u_first), (second, u_second) = planned
    assert first != second  # a new seed, a new model
    assert not np.allclose(u_first, u_second, rtol=0, atol=1e-9)  # and a new plan from the same state
    u_nominal = nominal.expert.label(state, StepContext(0, 0, 5)).commands
    assert not np.allclose(u_second, u_nominal, rtol=0, atol=1e-9)


def test_the_privileged_mpc_in_closed_loop_keeps_the_truth_of_its_episode(test_board):
    """Through run_episode (rig reset, then controller reset) the expert of each episode is that episode's."""
    from actors.episode import run_episode

    cfg = dataclasses.replace(presets.REAL, timeout_s=0.1)
    rig = SimRig(test_board, cfg)
    privileged = controllers.make(_options(controllers.PRIVILEGED), test_board, cfg, truth=controllers.simulator_truth(rig))
    for seed in (7, 8):
        run_episode(rig, privileged, seed)
        assert privileged.model == rig.truth.ball_model(0) != cfg.model
    assert privileged.describe()["privileged"]["experts_built"] == 2


def test_a_rig_without_a_truth_is_refused_saying_it_needs_the_simulator(test_board):
    assert controllers.simulator_truth(object()) is None
    with pytest.raises(UsageError, match="only the simulator draws"):
        controllers.make(_options(controllers.PRIVILEGED), test_board, presets.REAL, truth=None)


def test_eval_refuses_the_privileged_mpc_on_a_physical_board(capsys):
    code = main(["eval", "--controllers", "mpc,mpc-privileged", "--layout", "test", "--runs", "1", "--rig", "ros"])
    assert code == 2
    err = capsys.readouterr().err
    assert "mpc-privileged" in err and "--rig sim" in err


def test_a_privileged_spec_takes_the_mpc_s_forms(tmp_path):
    from deploy.commands.eval import parse_spec, split_specs

    fast = tmp_path / "fast.json"
    fast.write_text('{"nmpc": {"horizon": 38}}')
    assert split_specs(f"mpc,mpc-privileged,mpc-privileged@46,32:{fast}") == ["mpc", "mpc-privileged",
                                                                               f"mpc-privileged@46,32:{fast}"]
    assert parse_spec("mpc").controller.name == "mpc"
    plain = parse_spec("mpc-privileged", mpc_clock="cpu").controller
    assert plain.name == controllers.PRIVILEGED and plain.mpc_clock == "cpu"
    late = parse_spec(f"mpc-privileged@46,32:{fast}").controller
    assert late.name == controllers.PRIVILEGED and late.mpc_latency_ms == (46.0, 32.0) and late.mpc_expert.nmpc.horizon == 38


def test_eval_reports_the_privileged_mpc_beside_the_nominal_one(capsys, tmp_path):
    """The command as the measurement runs it, with a tiny budget: one expert built per episode's truth."""
    import json

    code = main(["eval", "--controllers", "mpc,mpc-privileged", "--layout", "test", "--runs", "2", "--seed", "3",
                 "--timeout", "0.2", "--out", str(tmp_path), "--json"])
    assert code == 0
    columns = json.loads(capsys.readouterr().out)["controllers"]
    assert set(columns) == {"mpc", "mpc-privileged"} and "privileged" not in columns["mpc"]
    assert columns["mpc-privileged"]["privileged"]["experts_built"] == 2
    assert columns["mpc-privileged"]["seeds"] == columns["mpc"]["seeds"] == [3, 4]


def test_the_privileged_labeller_builds_each_episodes_expert_on_the_virtual_machine(test_board):
    """A new model is new code: compiled, each episode would wait for a compile of its own (about 45 s)."""
    cfg = presets.REAL
    rig = SimRig(test_board, cfg)
    labeller = controllers.make_labeller(_options(controllers.PRIVILEGED), test_board, cfg,
                                         truth=controllers.simulator_truth(rig))
    assert labeller.expert.config.nmpc.compiled  # the nominal expert it is named after: the default, compiled
    rig.reset(3)
    labeller.forget()
    state = np.zeros(6)
    state[:2] = test_board.waypoints[0] + [0.004, -0.002]
    assert labeller.label(state, StepContext(0, 0, 3)).ok
    assert labeller.expert.model != cfg.model and labeller.expert.nmpc.library is None
    assert labeller.teacher.startswith("mpc-privileged@")
