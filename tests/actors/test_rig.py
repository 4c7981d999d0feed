import dataclasses

import numpy as np
import pytest

from actors.baseline import BaselineController
from actors.episode import Summary, run_episode
from actors.sim.rig import SimRig
from actors.sim.config import RigConfig
from common.roles import Controller


def test_same_seed_gives_the_same_episode(test_board):
    ctrl = BaselineController(test_board)
    a = run_episode(SimRig(test_board), ctrl, 4, record=True)
    b = run_episode(SimRig(test_board), ctrl, 4, record=True)
    assert a.to_json() == b.to_json()
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    c = run_episode(SimRig(test_board), ctrl, 5, record=True)
    assert not np.array_equal(a.trajectory[:50], c.trajectory[:50])


def test_baseline_reaches_the_goal_on_the_test_board(test_board):
    result = run_episode(SimRig(test_board), BaselineController(test_board), 0)
    assert result.status == "goal"
    assert result.distance == 1.0
    assert result.last_waypoint == len(test_board.waypoints) - 1


def test_timeout_ends_an_episode(test_board):
    cfg = dataclasses.replace(RigConfig(), timeout_s=1.0)
    result = run_episode(SimRig(test_board, cfg), BaselineController(test_board), 0)
    assert result.status == "timeout"
    assert result.steps == cfg.max_steps
    assert 0 < result.distance < 1


class _Stop(Controller):
    name = "stop"

    def reset(self, seed):
        pass

    def act(self, state, context):
        return -10 * state[4:6]  # hold the board level


def test_a_ball_that_falls_ends_in_fell(test_board):
    rig = SimRig(test_board, RigConfig(surface_deg=0.0))
    rig.reset(0, positions=np.array([[-0.06, -0.08]]))  # 15 mm from hole 1, rolling towards it
    rig.physics.vel[:] = [[0.0, -0.2]]
    status = None
    for _ in range(30):
        obs = rig.step(np.zeros(2))
        status = obs.status[0]
        if status != "running":
            break
    assert status == "fell"


def test_summary_has_the_evaluation_table(test_board):
    rig = SimRig(test_board)
    results = [run_episode(rig, BaselineController(test_board), s) for s in range(2)]
    results.append(run_episode(SimRig(test_board, RigConfig(timeout_s=0.5)), _Stop(), 9))
    s = Summary.of(results)
    assert s.runs == 3 and s.statuses == ("goal", "goal", "timeout")
    assert s.success_rate == 2 / 3
    assert s.success_time_s == np.mean([r.time_s for r in results[:2]])
    assert 0 < s.avg_distance < 1
    assert s.control_ms_mean > 0


def test_vectorised_rig_reports_per_ball_status(test_board):
    rig = SimRig(test_board, n=8)
    obs = rig.reset(0)
    for _ in range(5):
        obs = rig.step(np.zeros((8, 2)))
    assert obs.estimate.shape == (8, 6)
    assert list(obs.status) == ["running"] * 8


def test_nan_commands_hold_the_tilt_and_are_counted(test_board, caplog):
    rig = SimRig(test_board, RigConfig(surface_deg=0.0))
    rig.reset(0)
    for _ in range(5):
        rig.step(np.array([0.5, -0.5]))
    tilt = rig.true_state[0, 4:6].copy()
    with caplog.at_level("WARNING"):
        obs = rig.step(np.array([np.nan, np.inf]))
    assert rig.bad_commands == 1
    assert "non-finite command" in caplog.text
    assert obs.status[0] == "running"
    # The actuators decay toward zero rate: the tilt moves less than one full-rate step.
    assert np.all(np.abs(rig.true_state[0, 4:6] - tilt) < rig.config.model.rate_max * rig.config.dt)


def test_wrong_command_shape_is_refused(test_board):
    rig = SimRig(test_board, n=2)
    rig.reset(0)
    with pytest.raises(ValueError, match="expected 2 x 2 commands"):
        rig.step(np.zeros(3))


@pytest.mark.parametrize("start", [[0.2, 0.0], [np.nan, 0.0]])
def test_start_off_the_board_is_refused(test_board, start):
    with pytest.raises(ValueError, match="is not on the board"):
        SimRig(test_board).reset(0, positions=np.array([start]))



def test_a_drawn_start_near_a_wall_stays_on_the_board():
    """cyberrunner_easy starts 3 mm from its wall; the start noise (2 mm) used to draw some seeds off the board."""
    from common import layout as layouts

    easy = layouts.load("cyberrunner_easy")
    cfg = RigConfig()
    rig, limit = SimRig(easy, cfg), easy.centre_limit
    drawn_off = 0
    for seed in range(60):
        drawn = easy.start + np.random.default_rng(seed).normal(0.0, cfg.start_noise_m, (1, 2))
        drawn_off += int(np.any(np.abs(drawn) > limit))
        rig.reset(seed)  # raised "not on the board" for those
        assert np.all(np.abs(rig.physics.pos) <= limit)
    assert drawn_off > 0
