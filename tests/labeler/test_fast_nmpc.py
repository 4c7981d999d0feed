"""The fast expert's parts (issue 34): a coarse tail, obstacles along the reference, warm starts by SQP.

Built on the test board with a short plan (20 stages, 40 periods) on CasADi's virtual machine, so that the
tests take seconds; the same code runs the 38-stage plan of ``deploy/experts/fast.json``.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from common import config
from common.dynamics import NX
from common.roles import NMPC, StepContext
from labeler.config import ExpertConfig, NmpcConfig
from labeler.expert import Expert
from labeler.nmpc import SQP_CONVERGED, SQP_INFEASIBLE, NonlinearMpc, _sqp_verdict
from tests.labeler.conftest import DT

FAST = NmpcConfig(horizon=20, coarse=((4, 2), (4, 5)), obstacle_stride=1, obstacles_along_reference=True,
                  n_holes=3, n_walls_h=3, n_walls_v=3, warm_solver="sqp", sqp_step_tol=1e-2)
"""12 one-period stages, 4 of 2 periods, 4 of 5: 40 periods; warm starts by SQP."""


@pytest.fixture(scope="module")
def fast(test_board):
    return NonlinearMpc(test_board, Expert(test_board, dt=DT).model, FAST, dt=DT)


def _state(layout, waypoint=2, speed=0.03):
    a, b = layout.waypoints[waypoint], layout.waypoints[waypoint + 1]
    return np.concatenate([a + 0.3 * (b - a), speed * (b - a) / np.linalg.norm(b - a), np.zeros(2)])


def test_the_coarse_tail_spans_its_periods_and_is_handed_on_per_period(fast, test_board):
    pb = fast.problem
    assert FAST.stage_periods == (1,) * 12 + (2,) * 4 + (5,) * 4 and FAST.periods == 40
    np.testing.assert_array_equal(pb.boundaries, np.concatenate([np.arange(13), 12 + 2 * np.arange(1, 5), 20 + 5 * np.arange(1, 5)]))
    plan = fast.solve(_state(test_board), 2)
    assert plan.success, plan.status
    states, commands, _ = pb.unpack(plan.primal)
    assert plan.states.shape == (41, NX) and plan.commands.shape == (40, 2)
    np.testing.assert_array_equal(plan.states[pb.boundaries], states)  # the stages' own states at their boundaries
    np.testing.assert_array_equal(plan.commands, np.repeat(commands, FAST.stage_periods, axis=0))  # each held
    mid = plan.states[21]  # a period into the first 5-period stage: a fifth of the way along it
    np.testing.assert_allclose(mid, 0.8 * states[16] + 0.2 * states[17], rtol=0, atol=1e-15)


def test_a_shift_on_a_coarse_grid_takes_each_stage_from_its_time(fast):
    pb = fast.problem
    width = pb.stage_width
    # Each stage's states read its boundary's time in periods, its commands and slacks its index.
    full = np.zeros((pb.N + 1, width))
    full[:, :NX] = pb.boundaries[:, None]
    full[:-1, NX:] = np.arange(pb.N)[:, None]
    w = full.reshape(-1)[: pb.n_w]
    for steps in (1, 3, 7):
        moved, _, _ = pb.shift(w, w, np.zeros(sum(pb.rows)), steps)
        out = np.concatenate([moved, np.zeros(width - NX)]).reshape(pb.N + 1, width)
        time = np.minimum(pb.boundaries + steps, pb.boundaries[-1])
        np.testing.assert_allclose(out[:, :NX], np.repeat(time[:, None], NX, axis=1), atol=1e-12)  # interpolated in time
        stage = np.minimum(np.searchsorted(pb.boundaries, time, side="right") - 1, pb.N - 1)
        np.testing.assert_array_equal(out[:-1, NX], stage[:-1])  # the commands of the stage that time falls in


def test_coarse_blocks_that_do_not_fit_the_horizon_are_refused():
    with pytest.raises(config.ConfigError, match=r"coarse blocks .* at most horizon \(10\) stages"):
        config.merge(NmpcConfig(), {"horizon": 10, "coarse": [[8, 2], [4, 3]]})


def test_obstacles_along_the_reference_include_those_the_ball_is_not_near(brio_board):
    from common.geometry import BoardGeometry
    from labeler.scene import SceneBuilder

    scenes = SceneBuilder(BoardGeometry(brio_board), n_holes=3, n_walls_h=3, n_walls_v=3)
    state = _state(brio_board, 2)
    grid = NmpcConfig(horizon=38, coarse=((8, 2), (6, 10)))  # the fast expert's: 100 periods
    reference, _ = scenes.reference(state[:2], 2, 3, 0.06, DT, grid.horizon, np.cumsum((0,) + grid.stage_periods))
    near_ball, _, _ = scenes.obstacles(state[:2])
    along, _, _ = scenes.obstacles(state[:2], reference)
    ball_d = np.linalg.norm(along - state[:2], axis=1)
    path_d = np.linalg.norm(along[:, None] - reference[None], axis=2).min(axis=1)
    new = [i for i, h in enumerate(along) if not any(np.allclose(h, n) for n in near_ball)]
    assert new  # one the ball is not among the nearest to, but the path passes: closer to the path than to the ball
    assert all(path_d[i] < 0.5 * ball_d[i] for i in new)
    assert list(along[:, 0]) == sorted(along[:, 0]) or len(along) == 3  # board order, as the warm starts need
    # Every obstacle kept out of is at least as near to the ball or the path as any left out.
    others = [h for h in brio_board.holes if not any(np.allclose(h, a) for a in along)]
    reach = np.minimum(np.linalg.norm(np.asarray(others) - state[:2], axis=1),
                       np.linalg.norm(np.asarray(others)[:, None] - reference[None], axis=2).min(axis=1))
    assert np.minimum(ball_d, path_d).max() <= reach.min() + 2e-3  # (the path measured at every 4th point)


def test_an_sqp_warm_start_plans_like_a_cold_interior_point_solve(fast, test_board):
    s0 = _state(test_board)
    first = fast.solve(s0, 2)
    s1 = first.states[1] + np.r_[0.0005, -0.0005, 0.005, 0.0, 0.002, 0.0]  # the next estimate, a little off the plan
    warm = fast.solve(s1, 2, previous=first)
    cold = fast.solve(s1, 2)
    assert warm.success and warm.status == "converged", warm.status
    assert cold.success and cold.warm is False
    assert 1 <= warm.iterations <= 4 < cold.iterations  # SQP steps against interior-point iterations
    np.testing.assert_allclose(warm.commands[0], cold.commands[0], atol=2e-3)
    assert np.abs(warm.states[:, :2] - cold.states[:, :2]).max() < 2e-4


def test_sqp_converges_only_on_a_small_last_step_at_a_feasible_point():
    assert _sqp_verdict({"return_status": SQP_CONVERGED, "success": False}, 1e-8, FAST)["success"] is True
    infeasible = _sqp_verdict({"return_status": SQP_CONVERGED, "success": False}, 1e-3, FAST)
    assert infeasible["success"] is False and "infeasible" in infeasible["return_status"]
    assert _sqp_verdict({"return_status": SQP_CONVERGED}, float("inf"), FAST)["success"] is False
    assert _sqp_verdict({"return_status": "Maximum_Iterations_Exceeded", "success": False}, 0.0, FAST)["success"] is False


def test_a_warm_sqp_solve_that_fails_is_retried_cold(test_board):
    config = ExpertConfig(nmpc=replace(FAST, sqp_max_iter=1, sqp_step_tol=1e-9), plan_delay_steps=0)
    expert = Expert(test_board, dt=DT, config=config)
    s = _state(test_board)
    assert expert.label(s, StepContext(0, 2, 5)).status == "ok"
    s1 = s + np.r_[0.001, 0, 0.01, 0, 0, 0]
    warm = expert.nmpc.solve(s1, 2, previous=expert.nmpc.solve(s, 2))
    assert not warm.success and warm.status == "Maximum_Iterations_Exceeded" and warm.iterations == 1
    label = expert.label(s1, StepContext(1, 2, 5))
    assert label.ok and label.solver == NMPC and label.warm and label.status == "ok"
    cold = expert.nmpc.solve(s1, 2)
    assert label.iterations == cold.iterations > 1  # the plan of the cold retry, not of the one-step SQP
    np.testing.assert_array_equal(label.commands, cold.commands[0])


def _nudged(test_board, mpc):
    """A first plan and the next estimate, off that plan by more than a step within 1e-2 would settle."""
    s = _state(test_board)
    first = mpc.solve(s, 2)
    return first, first.states[1] + np.r_[0.002, -0.002, 0.02, 0.0, 0.004, 0.0]


def test_an_sqp_solve_whose_small_last_step_left_it_infeasible_takes_one_more(test_board):
    # A step tolerance of 1 stops after one step, whose point still misses the nonlinear rows.
    loose = replace(FAST, sqp_step_tol=1.0)
    once = NonlinearMpc(test_board, Expert(test_board, dt=DT).model, loose, dt=DT)
    first, s1 = _nudged(test_board, once)
    failed = once.solve(s1, 2, previous=first)
    assert not failed.success and failed.status.startswith(SQP_INFEASIBLE) and failed.iterations == 1
    more = NonlinearMpc(test_board, Expert(test_board, dt=DT).model, replace(loose, sqp_feasibility_steps=2), dt=DT)
    plan = more.solve(s1, 2, previous=first)
    assert plan.success and plan.status == "converged" and plan.iterations == 2  # one step more was enough
    np.testing.assert_allclose(plan.commands[0], more.solve(s1, 2).commands[0], atol=2e-3)  # the cold plan's


def test_a_cold_start_by_sqp_plans_like_fatrop_in_fewer_steps(fast, test_board):
    by_sqp = NonlinearMpc(test_board, Expert(test_board, dt=DT).model, replace(FAST, cold_by_sqp=True), dt=DT)
    s0 = _state(test_board)
    plan, fatrop = by_sqp.solve(s0, 2), fast.solve(s0, 2)
    assert plan.success and plan.status == "converged" and not plan.warm, plan.status
    assert plan.iterations < fatrop.iterations
    np.testing.assert_allclose(plan.commands[0], fatrop.commands[0], atol=2e-3)
    assert np.abs(plan.states[:, :2] - fatrop.states[:, :2]).max() < 2e-4


def test_a_failed_sqp_solve_is_carried_on_by_fatrop_from_where_it_stopped(fast, test_board):
    stuck = replace(FAST, sqp_max_iter=1, sqp_step_tol=1e-9, sqp_rescue=True, cold_by_sqp=True)
    mpc = NonlinearMpc(test_board, Expert(test_board, dt=DT).model, stuck, dt=DT)
    first, s1 = _nudged(test_board, mpc)
    assert first.success and first.status.startswith("sqp: Maximum_Iterations_Exceeded; fatrop from there: ")
    warm = mpc.solve(s1, 2, previous=first)
    assert warm.success and warm.warm and warm.status.startswith("sqp: Maximum_Iterations_Exceeded; fatrop from there: ")
    cold = fast.solve(s1, 2)  # fatrop from the cold guess
    assert 1 < warm.iterations < 1 + cold.iterations  # the one SQP step, then fewer iterations than from afar
    np.testing.assert_allclose(warm.commands[0], cold.commands[0], atol=2e-3)


def test_sqp_cold_starts_need_the_sqp_warm_solver():
    with pytest.raises(config.ConfigError, match="cold_by_sqp needs warm_solver 'sqp'"):
        config.merge(NmpcConfig(), {"cold_by_sqp": True})


def test_a_moving_cold_guess_runs_at_the_reference_speed_and_plans_the_same(test_board):
    model = Expert(test_board, dt=DT).model
    at_rest = NonlinearMpc(test_board, model, replace(FAST, cold_by_sqp=True), dt=DT)
    moving = NonlinearMpc(test_board, model, replace(FAST, cold_by_sqp=True, cold_guess_moving=True), dt=DT)
    s0 = _state(test_board)
    scene = moving.scene(s0, 2)
    pb = moving.problem
    rest_w = at_rest.problem.cold_guess(s0, scene).copy()
    w = pb.cold_guess(s0, scene)
    full = np.concatenate([w, np.zeros(pb.stage_width * (pb.N + 1) - len(w))]).reshape(pb.N + 1, pb.stage_width)
    rest = np.concatenate([rest_w, np.zeros(len(full.ravel()) - len(rest_w))]).reshape(full.shape)
    np.testing.assert_array_equal(full[0, :NX], s0)  # the first stage is the state itself
    np.testing.assert_array_equal(full[:, :2], rest[:, :2])  # the same positions
    assert not rest[1:, 2:4].any()  # the default rests on the reference
    # Its velocity at a boundary is the reference's centred difference there, from the stage times.
    t = np.asarray(pb.boundaries, float) * DT
    k = 5
    want = (scene.reference[k + 1] - scene.reference[k - 1]) / (t[k + 1] - t[k - 1])
    np.testing.assert_allclose(full[k, 2:4], want, rtol=1e-9)
    assert np.linalg.norm(want) > 0.01  # the reference moves
    a, b = at_rest.solve(s0, 2), moving.solve(s0, 2)
    assert a.success and b.success and not b.warm
    assert b.iterations <= a.iterations
    np.testing.assert_allclose(b.commands[0], a.commands[0], atol=2e-3)
