"""The linear MPC fallback: 20 stages toward the next waypoint, at rest and level, on the linear model."""
from __future__ import annotations

import numpy as np
import pytest

from common.dynamics import PlateModel
from common.geometry import BoardGeometry
from labeler.config import QpConfig
from labeler.lmpc import LinearMpc
from labeler.scene import SceneBuilder
from tests.labeler.conftest import DT


@pytest.fixture(scope="module")
def lmpc(test_board):
    scenes = SceneBuilder(BoardGeometry(test_board), n_holes=2, n_walls_h=1, n_walls_v=1)
    return LinearMpc(scenes, PlateModel(), QpConfig(), dt=DT)


def test_reference_heads_for_the_next_waypoint_at_rest_and_level(lmpc, test_board):
    state = np.array([-0.09, -0.04, 0.02, 0.0, 0.01, 0.0])  # on segment 0, rolling along it
    ref = lmpc.reference(state, 0)
    c = lmpc.config
    assert ref.shape == (c.horizon, 6)
    points, target = lmpc.scenes.reference(state[:2], 0, 1, c.reference_speed, DT, c.horizon)
    assert target == 1  # one waypoint ahead, not the planner's three
    np.testing.assert_array_equal(ref[:, :2], points[1:])  # stages 1..N
    np.testing.assert_array_equal(ref[:, 2:], 0.0)  # at rest and level
    step = np.linalg.norm(np.diff(ref[:, :2], axis=0), axis=1)
    np.testing.assert_allclose(step, c.reference_speed * DT, rtol=1e-9)
    # Closer to the waypoint, the reference stops at it.
    near = lmpc.reference(np.array([-0.05, -0.04, 0, 0, 0, 0]), 0)
    np.testing.assert_allclose(near[-1, :2], test_board.waypoints[1], atol=1e-12)


def test_solve_rolls_the_ball_toward_the_next_waypoint(lmpc, test_board):
    # At rest on segment 1, which runs along +x: tilt alpha positive, beta about level.
    state = np.array([0.0, -0.04, 0.0, 0.0, 0.0, 0.0])
    result = lmpc.solve(state, 1)
    assert result.success, result.status
    assert result.commands.shape == (lmpc.config.horizon, 2) and result.states.shape == (lmpc.config.horizon + 1, 6)
    assert result.commands[0, 0] > 0.1 and abs(result.commands[0, 1]) < 0.1 * result.commands[0, 0]
    assert result.states[-1, 0] > state[0] + 0.001  # the predicted ball moved toward waypoint 2
    model = lmpc.mpc.model
    assert np.all(np.abs(result.commands) <= model.rate_max + 1e-9)
    assert np.all(np.abs(result.states[1:, 4:6]) <= model.tilt_max + 1e-6)


def test_solve_follows_the_path_around_a_corner(lmpc, test_board):
    # Near waypoint 3 of test the path turns from +x/+y to +y: the fallback heads up the board.
    state = np.concatenate([test_board.waypoints[3] + [0.0, 0.005], np.zeros(4)])
    result = lmpc.solve(state, 3)
    assert result.success
    assert result.commands[0, 1] > 0.1 and result.states[-1, 1] > state[1]
