"""The MPC's alternative settings: superellipse walls, the qpoases QP solver, the IPOPT NLP solver."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from common.dynamics import PlateModel
from labeler.condensed import CondensedMpc
from labeler.config import NmpcConfig, QpConfig
from labeler.nmpc import NonlinearMpc
from tests.labeler.conftest import DT
from tests.labeler.test_nmpc import TOL, _clearances, _state_near_path


# -- superellipse walls ------------------------------------------------------------

@pytest.fixture(scope="module")
def superellipse(brio_board):
    return NonlinearMpc(brio_board, PlateModel(), replace(NmpcConfig(), wall_shape="superellipse"), dt=DT)


def _row(nmpc, kind, wall, position):
    """The stage-0 obstacle row of ``wall`` (one of the scene's ``walls_h`` or ``walls_v``) for a ball
    at ``position``, read from the problem's constraint function (no command, no slack)."""
    pb, c = nmpc.problem, nmpc.problem.config
    state = np.concatenate([position, np.zeros(4)])
    scene = nmpc.scene(state, 0)
    w = pb.cold_guess(state, scene)
    w[6:10] = 0.0
    rows = pb.constraints(w, pb.parameters(state, scene))[12 : 12 + pb.n_obstacles]
    walls, first = (scene.walls_h, c.n_holes) if kind == "h" else (scene.walls_v, c.n_holes + c.n_walls_h)
    j = int(np.flatnonzero(np.all(walls == wall, axis=1))[0])
    return float(rows[first + j])


def _longest(walls):
    return walls[np.argmax(walls[:, 1] - walls[:, 0])]


def test_superellipse_rows_are_zero_on_the_grown_wall_and_negative_inside(superellipse, brio_board):
    reach = brio_board.ball_radius + brio_board.wall_half_thickness
    h = brio_board.wall_half_thickness
    x0, x1, y = wall = _longest(brio_board.walls_h)
    mid, half = (x0 + x1) / 2, (x1 - x0) / 2 - h
    assert half > reach  # long along x, so that swapped axes would show
    for point in [(mid, y + reach), (mid, y - reach), (mid + half + reach, y), (mid - half - reach, y)]:
        assert _row(superellipse, "h", wall, np.array(point)) == pytest.approx(0.0, abs=1e-9)
    assert _row(superellipse, "h", wall, np.array([mid, y + 2 * reach])) > 0.5  # well clear
    assert _row(superellipse, "h", wall, np.array([mid, y + 0.5 * reach])) < 0  # touching: the row is violated


def test_superellipse_vertical_walls_are_long_along_y(test_board):
    # brio's vertical walls are stubs; the test board has a long one.
    nmpc = NonlinearMpc(test_board, PlateModel(), replace(NmpcConfig(), wall_shape="superellipse"), dt=DT)
    reach = test_board.ball_radius + test_board.wall_half_thickness
    y0, y1, x = wall = _longest(test_board.walls_v)
    mid, half = (y0 + y1) / 2, (y1 - y0) / 2 - test_board.wall_half_thickness
    assert half > reach
    for point in [(x + reach, mid), (x - reach, mid), (x, mid + half + reach)]:
        assert _row(nmpc, "v", wall, np.array(point)) == pytest.approx(0.0, abs=1e-9)
    assert _row(nmpc, "v", wall, np.array([x + 0.5 * reach, mid])) < 0


@pytest.mark.parametrize("waypoint", [5, 44])
def test_superellipse_plan_keeps_out_of_holes_and_walls(superellipse, brio_board, waypoint):
    plan = superellipse.solve(_state_near_path(brio_board, waypoint, 0.5, 0.05), waypoint)
    assert plan.success, plan.status
    holes, walls = _clearances(brio_board, plan.states[1:, :2])
    assert holes.min() >= brio_board.hole_radius + superellipse.config.hole_margin_m - TOL
    assert walls.min() >= brio_board.ball_radius - TOL


def test_unknown_wall_shape_is_refused(test_board):
    with pytest.raises(ValueError, match="unknown wall_shape 'round'; choose capsule or superellipse"):
        NonlinearMpc(test_board, PlateModel(), replace(NmpcConfig(), wall_shape="round"), dt=DT)


# -- qpoases ----------------------------------------------------------------------

@pytest.mark.parametrize("horizon", [18, 20])
def test_qpoases_gives_the_same_commands_as_daqp(horizon):
    model = PlateModel()
    rng = np.random.default_rng(horizon)
    daqp = CondensedMpc(model, replace(QpConfig(), horizon=horizon), dt=DT)
    qpoases = CondensedMpc(model, replace(QpConfig(), horizon=horizon, solver="qpoases"), dt=DT)
    for _ in range(5):
        state = np.concatenate([rng.normal(0, 0.03, 2), rng.normal(0, 0.05, 2), rng.normal(0, 0.05, 2)])
        ref = np.zeros((horizon, 6))
        ref[:, :2] = rng.normal(0, 0.05, 2)  # some far enough to hit the tilt limits
        a, b = daqp.solve(state, ref), qpoases.solve(state, ref)
        assert a.success and b.success, (a.status, b.status)
        assert b.status == "Successful return."  # qpOASES's own words: it did run
        np.testing.assert_allclose(b.commands, a.commands, atol=1e-5)


def test_unknown_qp_solver_is_refused():
    with pytest.raises(ValueError, match="unknown QP solver 'osqp'; choose one of"):
        CondensedMpc(PlateModel(), replace(QpConfig(), solver="osqp"), dt=DT)


# -- ipopt ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ipopt(brio_board):
    return NonlinearMpc(brio_board, PlateModel(), replace(NmpcConfig(), solver="ipopt"), dt=DT)


def test_ipopt_plans_like_fatrop_cold_and_warm(ipopt, brio_expert, brio_board):
    fatrop = brio_expert.nmpc
    s0 = _state_near_path(brio_board, 20, 0.3, 0.05)
    a, b = fatrop.solve(s0, 20), ipopt.solve(s0, 20)
    assert a.success and b.success, b.status
    assert b.status == "Solve_Succeeded"  # IPOPT's own status: it did run
    np.testing.assert_allclose(b.commands[0], a.commands[0], atol=0.05)
    assert np.abs(b.states[:, :2] - a.states[:, :2]).max() < 1e-3
    warm = ipopt.solve(b.states[1], 20, previous=b, shift=1)
    assert warm.success and warm.warm, warm.status
    assert warm.iterations < b.iterations  # the warm start pays


def test_unknown_nlp_solver_is_refused(test_board):
    with pytest.raises(ValueError, match="unknown solver 'snopt'; choose one of"):
        NonlinearMpc(test_board, PlateModel(), replace(NmpcConfig(), solver="snopt"), dt=DT)
