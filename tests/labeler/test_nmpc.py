"""The nonlinear plan keeps out of holes and walls, and warm starts agree with cold ones."""
from __future__ import annotations

import numpy as np
import pytest

from common import dynamics
from common.geometry import BoardGeometry

# Numerical allowance on clearances: the capsule walls are smoothed by 1 mm-scale terms.
TOL = 3e-4


def _clearances(layout, positions):
    holes = np.linalg.norm(positions[:, None] - layout.holes[None], axis=2).min(axis=1)
    walls = BoardGeometry(layout).wall_clearance(positions)
    return holes, walls


def _state_near_path(layout, waypoint, t, speed):
    a, b = layout.waypoints[waypoint], layout.waypoints[waypoint + 1]
    direction = (b - a) / np.linalg.norm(b - a)
    return np.concatenate([a + t * (b - a), speed * direction, np.zeros(2)])


@pytest.mark.parametrize("waypoint", [0, 5, 17, 44, 71])
def test_plan_keeps_out_of_holes_and_walls(brio_expert, brio_board, waypoint):
    nmpc = brio_expert.nmpc
    plan = nmpc.solve(_state_near_path(brio_board, waypoint, 0.5, 0.05), waypoint)
    assert plan.success, plan.status
    holes, walls = _clearances(brio_board, plan.states[1:, :2])
    keep = brio_board.hole_radius + nmpc.config.hole_margin_m
    assert holes.min() >= keep - TOL
    assert walls.min() >= brio_board.ball_radius - TOL
    assert np.all(np.abs(plan.commands) <= brio_expert.model.rate_max + 1e-6)
    assert np.all(np.abs(plan.states[1:, 4:6]) <= brio_expert.model.tilt_max + 1e-6)


def test_plan_steers_a_ball_rolling_at_a_hole_around_it(brio_expert, brio_board):
    # Between waypoints 2 and 3 of brio, rolling straight at the hole below the path.
    hole = brio_board.holes[np.argmin(np.linalg.norm(brio_board.holes - brio_board.waypoints[2], axis=1))]
    start = brio_board.waypoints[2]
    heading = (hole - start) / np.linalg.norm(hole - start)
    state = np.concatenate([start, 0.03 * heading, np.zeros(2)])
    plan = brio_expert.nmpc.solve(state, 2)
    assert plan.success, plan.status
    # The plan's own model, rolled out with the planned commands, never falls in.
    s = state.copy()
    for u in plan.commands:
        s = dynamics.rk4(lambda a, b: dynamics.derivative(a, b, brio_expert.model), s, u, brio_expert.dt)
        assert np.min(np.linalg.norm(brio_board.holes - s[:2], axis=1)) > brio_board.hole_radius


def test_plan_heads_for_the_waypoint_three_ahead(brio_expert, brio_board):
    plan = brio_expert.nmpc.solve(_state_near_path(brio_board, 10, 0.1, 0.0), 10)
    assert plan.success
    assert plan.scene.target_waypoint == 13
    assert np.linalg.norm(plan.states[-1, :2] - brio_board.waypoints[13]) < 0.005


def test_warm_and_cold_starts_agree(brio_expert, brio_board):
    nmpc = brio_expert.nmpc
    s0 = _state_near_path(brio_board, 20, 0.3, 0.05)
    first = nmpc.solve(s0, 20)
    s1 = dynamics.rk4(lambda a, b: dynamics.derivative(a, b, brio_expert.model), s0, first.commands[0], nmpc.dt)
    warm = nmpc.solve(s1, 20, previous=first, shift=1)
    cold = nmpc.solve(s1, 20)
    assert warm.success and cold.success
    assert warm.warm and not cold.warm
    # Started from the shifted solution it needs half the iterations or fewer (measured: 3 against 7;
    # the warm solver's settings alone, from a cold guess, take 5).
    assert warm.iterations <= cold.iterations // 2
    np.testing.assert_allclose(warm.commands[0], cold.commands[0], atol=0.05)
    assert np.abs(warm.states[:, :2] - cold.states[:, :2]).max() < 1e-3


@pytest.fixture(scope="module")
def solved(brio_expert, brio_board):
    return brio_expert.nmpc.solve(_state_near_path(brio_board, 30, 0.5, 0.04), 30)


def _dynamics_residuals(pb, w, p):
    """(N, 6) residual of each stage's dynamics rows, read through CasADi's own constraint
    function (not through the numpy layout that shift and unpack share)."""
    g = pb.constraints(w, p)
    starts = np.cumsum([0] + pb.rows)[:-1]
    return np.stack([g[s : s + 6] for s in starts])


@pytest.mark.parametrize("steps", [1, 2, 3])
def test_shift_moves_the_primal_solution_steps_stages_earlier(brio_expert, solved, steps):
    pb = brio_expert.nmpc.problem
    p = pb.parameters(solved.states[0], solved.scene)
    w, _, _ = pb.shift(solved.primal, solved.lam_x, solved.lam_g, steps)
    assert len(w) == len(solved.primal)
    before, after = _dynamics_residuals(pb, solved.primal, p), _dynamics_residuals(pb, w, p)
    # Stage k of the shifted guess is stage k + steps of the solution: the same dynamics
    # residual (CasADi evaluates x_{k+1} - F(x_k, u_k) on the variables where it put them).
    np.testing.assert_array_equal(after[: pb.N - steps], before[steps:])
    states, commands, _ = pb.unpack(w)
    np.testing.assert_array_equal(states[: pb.N + 1 - steps], solved.states[steps:])
    # The tail holds the last planned state with the last planned command.
    np.testing.assert_array_equal(states[pb.N + 1 - steps :], np.repeat(solved.states[-1:], steps, axis=0))
    np.testing.assert_array_equal(commands[pb.N - steps :], np.repeat(solved.commands[-1:], steps, axis=0))


def _tagged_duals(pb):
    """lam_g whose every row says which stage and which row of it it is: stage + row / 1000."""
    return np.concatenate([k + np.arange(rows) / 1000.0 for k, rows in enumerate(pb.rows)])


@pytest.mark.parametrize("steps", [1, 2, 3])
def test_shift_moves_the_duals_across_the_obstacle_stride(brio_expert, solved, steps):
    pb = brio_expert.nmpc.problem
    c = pb.config
    assert c.obstacle_stride == 2 and c.obstacle_stride_after < pb.N  # the layout this test is about
    assert sum(pb.rows) == len(solved.lam_g)
    _, lam_x, lam_g = pb.shift(solved.primal, solved.lam_x, _tagged_duals(pb), steps)
    assert len(lam_g) == len(solved.lam_g)
    guarded = [k < c.obstacle_stride_after or (k - c.obstacle_stride_after) % c.obstacle_stride == 0 for k in range(pb.N)]
    n_obs = pb.n_obstacles
    at = 0
    for k, rows in enumerate(pb.rows):
        block = lam_g[at : at + rows]
        at += rows
        src = min(k + steps, pb.N - 1)
        np.testing.assert_array_equal(block[:6], src + np.arange(6) / 1000.0)  # dynamics from stage k + steps
        if k == 0:
            np.testing.assert_array_equal(block[6:12], np.arange(6, 12) / 1000.0)  # the initial state's rows stay
        if guarded[k]:
            # From the obstacle rows of stage k + steps, or of its guarded neighbour where the stride skips it.
            source = src if guarded[src] else src - 1
            first = 12 if source == 0 else 6
            np.testing.assert_array_equal(block[-n_obs:], source + np.arange(first, first + n_obs) / 1000.0)
    # Bound multipliers move with the primal, stage by stage.
    width = pb.stage_width
    np.testing.assert_array_equal(lam_x[: (pb.N - steps) * width], solved.lam_x[steps * width : pb.N * width])
