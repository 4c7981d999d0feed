import dataclasses
import math

import numpy as np
import pytest

from actors.sim.physics import BallPhysics
from actors.sim.config import RigConfig
from common import layout
from common.dynamics import PlateModel
from common.layout import from_dict

FLAT = RigConfig(surface_deg=0.0)


def _board(**extra):
    raw = {
        "name": "box", "board": {"width": 0.276, "height": 0.231},
        "ball_radius": 0.006, "hole_radius": 0.0075, "wall_half_thickness": 0.0025,
        "walls_h": [[-0.1, 0.1, 0.0]], "walls_v": [[-0.1, -0.02, 0.05]], "holes": [],
        "waypoints": [[-0.1, -0.05], [-0.1, -0.08]],
    }
    raw.update(extra)
    return from_dict(raw)


def _top_speed(model: PlateModel, board) -> float:
    """Fastest the actuators can make the ball: full tilt along the board's diagonal."""
    a = model.gain * math.sin(float(model.tilt_max.max()))
    return math.sqrt(2 * a * math.hypot(board.width, board.height))


@pytest.mark.parametrize("factor", [1.0, 3.0, 10.0])
def test_no_tunnelling_through_a_wall_at_any_speed(factor):
    board = _board(walls_h=[[-0.138, 0.138, 0.0]], walls_v=[[-0.1, -0.02, 0.05]])  # wall from border to border
    ph = BallPhysics(board, FLAT, n=200)
    rng = np.random.default_rng(0)
    speed = factor * _top_speed(FLAT.model, board)
    x = rng.uniform(-0.09, 0.09, 200)
    ph.place(slice(None), np.column_stack([x, np.full(200, -0.03)]), vel=np.column_stack([rng.normal(0, 0.2, 200), np.full(200, speed)]))
    for _ in range(60):
        ph.step(np.zeros((200, 2)))
        # A ball that started below the wall at y = 0 stays below it, clear of its body.
        assert np.all(ph.pos[:, 1] <= -(board.ball_radius + board.wall_half_thickness) + 1e-9)
    assert ph.contacts > 0


def test_collisions_never_add_energy():
    model = dataclasses.replace(PlateModel(), damping=0.0, rolling_resistance=0.0)
    cfg = dataclasses.replace(FLAT, model=model, restitution=0.8)
    board = _board()
    ph = BallPhysics(board, cfg, n=300)
    rng = np.random.default_rng(1)
    ph.place(slice(None), rng.uniform([-0.12, -0.1], [0.12, 0.1], (300, 2)), vel=rng.normal(0, 0.4, (300, 2)))
    ph.place(slice(None), np.where(np.abs(ph.pos[:, 1:2]) < 0.01, ph.pos + [0, 0.02], ph.pos), vel=ph.vel)
    energy = (ph.vel**2).sum(axis=1)
    for _ in range(100):
        ph.step(np.zeros((300, 2)))
        new = (ph.vel**2).sum(axis=1)
        assert np.all(new <= energy * (1 + 1e-9) + 1e-15)
        energy = new
    assert ph.contacts > 0


def test_restitution_sets_the_rebound_speed():
    board = _board(walls_h=[], walls_v=[])
    ph = BallPhysics(board, FLAT, n=1)
    ph.place(0, np.array([0.12, 0.0]), vel=np.array([0.3, 0.0]))
    for _ in range(10):
        ph.step(np.zeros((1, 2)))
    assert ph.vel[0, 0] < 0
    assert abs(ph.vel[0, 0]) == pytest.approx(FLAT.restitution * 0.3, rel=0.05)
    assert ph.pos[0, 0] <= board.width / 2 - board.ball_radius + 1e-12


def test_ball_falls_into_a_hole():
    board = _board(holes=[[0.0, -0.06]])
    ph = BallPhysics(board, FLAT, n=2)
    ph.place(slice(None), np.array([[-0.05, -0.06], [-0.05, -0.09]]), vel=np.array([[0.2, 0.0], [0.2, 0.0]]))
    fell_at = [None, None]
    for k in range(40):
        fell = ph.step(np.zeros((2, 2)))
        for i in np.flatnonzero(fell):
            fell_at[i] = k
    assert fell_at[0] is not None and fell_at[1] is None  # only the ball rolling over the hole is lost
    assert not ph.alive[0] and ph.alive[1]
    assert np.linalg.norm(ph.pos[0] - [0.0, -0.06]) < board.hole_radius


def test_actuator_lags_are_18_and_38_ms():
    """From rest under a held command below the rate limit, a first-order lag reaches
    ``1 - exp(-t / tau)`` of it; the rig's defaults are the measured 18 ms (alpha) and 38 ms (beta)."""
    assert (FLAT.lag_alpha_s, FLAT.lag_beta_s) == (0.018, 0.038)
    board = layout.load("test")
    ph = BallPhysics(board, FLAT, n=1)
    ph.place(0, np.array([-0.1, -0.04]))
    command = np.array([1.0, -1.0])  # inside the 1.5 rad/s limit
    for k in range(1, 4):
        ph.step(command[None])
        t = k * FLAT.dt
        np.testing.assert_allclose(ph.rate[0], command * (1 - np.exp(-t / np.array([0.018, 0.038]))), rtol=1e-9)
    # The lag the rate shows, read back: tau = -t / ln(1 - rate / command).
    tau = -3 * FLAT.dt / np.log(1 - ph.rate[0] / command)
    np.testing.assert_allclose(tau, [0.018, 0.038], rtol=1e-9)


def test_actuators_respect_rate_and_angle_limits():
    board = layout.load("test")
    ph = BallPhysics(board, FLAT, n=1)
    ph.place(0, np.array([-0.1, -0.04]))
    ph.step(np.array([[10.0, -10.0]]))  # far beyond the rate limit
    assert np.all(np.abs(ph.rate[0]) <= FLAT.model.rate_max + 1e-12)
    for _ in range(100):
        ph.step(np.array([[10.0, -10.0]]))
        assert np.all(np.abs(ph.tilt[0]) <= FLAT.model.tilt_max + 1e-12)
    np.testing.assert_allclose(ph.tilt[0], [FLAT.model.tilt_max[0], -FLAT.model.tilt_max[1]])


def test_surface_perturbs_a_ball_on_a_level_board():
    board = _board(walls_h=[], walls_v=[])
    flat = BallPhysics(board, FLAT, n=1)
    rough = BallPhysics(board, dataclasses.replace(FLAT, surface_deg=0.5), n=1)
    for ph in (flat, rough):
        ph.place(0, np.array([0.0, -0.05]))
        for _ in range(30):
            ph.step(np.zeros((1, 2)))
    assert np.allclose(flat.vel, 0.0)
    assert np.linalg.norm(rough.vel) > 1e-3


def test_default_surface_has_a_0_15_degree_rms_slope():
    """The RMS over the board and both axes is the configured 0.15 degrees; each axis gets
    it in expectation over the random wave directions (this seeded field: 0.133 and 0.163)."""
    cfg = RigConfig()
    assert cfg.surface_deg == 0.15
    board = layout.load("brio")
    ph = BallPhysics(board, cfg, n=1)
    points = np.random.default_rng(0).uniform(-board.half_extent, board.half_extent, (20000, 2))
    slope = np.degrees(ph.surface.slope(points))
    assert np.sqrt((slope**2).mean()) == pytest.approx(0.15, rel=0.03)
    np.testing.assert_allclose(np.sqrt((slope**2).mean(axis=0)), 0.15, rtol=0.2)


def test_many_balls_step_like_one():
    board = layout.load("test")
    rng = np.random.default_rng(3)
    starts = rng.uniform([-0.12, -0.1], [0.12, -0.01], (16, 2))
    cmds = rng.normal(0, 0.5, (40, 16, 2))
    batch = BallPhysics(board, FLAT, n=16)
    batch.place(slice(None), starts)
    for c in cmds:
        batch.step(c)
    for i in (0, 5, 11):
        one = BallPhysics(board, FLAT, n=1)
        one.place(0, starts[i])
        for c in cmds:
            one.step(c[i : i + 1])
        np.testing.assert_allclose(one.pos[0], batch.pos[i], atol=1e-12)
