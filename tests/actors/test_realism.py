"""Issue 9's realism knobs: each has an effect when set and none at zero, and does what its doc says."""
from __future__ import annotations

import dataclasses
import hashlib
import math

import numpy as np
import pytest

from actors.sim import presets
from actors.sim.collision import resolve_contacts
from actors.sim.kalman import KalmanFilter
from actors.sim.mismatch import Truth, nominal_truth
from actors.sim.physics import BallPhysics
from actors.sim.rig import SimRig
from actors.sim.config import RigConfig
from actors.sim.surface import Dents, HeightField, board_digest, build_surface
from common import layout
from common.layout import from_dict

NOMINAL, REAL = presets.NOMINAL, presets.REAL
FLAT = RigConfig(surface_deg=0.0)

# Each knob with the companions it needs to act (dents need a count and a slope).
KNOBS = {
    "wall_friction": {},
    "mismatch_damping": {},
    "mismatch_rolling_resistance": {},
    "mismatch_gain": {},
    "mismatch_lag": {},
    "tilt_offset_deg": {},
    "backlash_deg": {},
    "surface_from_board": {},
    "surface_dents": {"surface_dent_deg": 0.6},
    "surface_dent_deg": {"surface_dents": 12},
    "tilt_latency_s": {},
    "camera_jitter_s": {},
    "frame_drop_prob": {},
}


def _digest(cfg: RigConfig, board, steps: int = 500, n: int = 4) -> str:
    """Digest of a vectorised rig driven by smooth random commands (into walls and around holes)."""
    rng = np.random.default_rng(11)
    rig = SimRig(board, cfg, n=n)
    obs = rig.reset(3)
    u = np.zeros((n, 2))
    h = hashlib.sha256()
    for _ in range(steps):
        u = 0.95 * u + 0.3 * rng.standard_normal((n, 2))
        obs = rig.step(u)
        h.update(rig.true_state.tobytes())
        h.update(obs.estimate.tobytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def nominal_digest(test_board):
    return _digest(NOMINAL, test_board)


def test_every_real_knob_is_covered():
    covered = set(KNOBS) | {"surface_deg", "surface_dent_radius_m"}
    assert set(presets.REAL_VALUES) <= covered, f"knobs without an effect test: {set(presets.REAL_VALUES) - covered}"


def test_the_surface_amplitude_acts_and_zero_is_a_flat_board(test_board, nominal_digest):
    """``surface_deg`` is on in the nominal rig too (0.15): its zero is a flat board, not the nominal rig."""
    assert _digest(dataclasses.replace(NOMINAL, surface_deg=REAL.surface_deg), test_board) != nominal_digest
    flat = build_surface(test_board, dataclasses.replace(NOMINAL, surface_deg=0.0))
    pts = np.random.default_rng(2).uniform(-0.1, 0.1, (100, 2))
    assert flat.flat and np.all(flat.slope(pts) == 0.0)


def test_the_dent_radius_acts_on_the_dents(test_board):
    dents = dataclasses.replace(NOMINAL, surface_dents=12, surface_dent_deg=0.5)
    wider = dataclasses.replace(dents, surface_dent_radius_m=0.02)
    assert _digest(dents, test_board) != _digest(wider, test_board)


@pytest.mark.parametrize("knob", sorted(KNOBS))
def test_a_knob_has_an_effect_when_set(test_board, nominal_digest, knob):
    value = presets.REAL_VALUES.get(knob, KNOBS.get(knob))
    cfg = dataclasses.replace(NOMINAL, **{knob: value}, **KNOBS[knob])
    assert _digest(cfg, test_board) != nominal_digest


def _zero(knob: str):
    return False if knob == "surface_from_board" else type(getattr(NOMINAL, knob))(0)


def test_the_nominal_rig_runs_every_knob_without_companions_at_zero():
    """So the nominal digest is each such knob's zero: running it again would only repeat the nominal rig."""
    assert {knob: getattr(NOMINAL, knob) for knob in KNOBS if not KNOBS[knob]} == {
        knob: _zero(knob) for knob in KNOBS if not KNOBS[knob]}


@pytest.mark.parametrize("knob", sorted(k for k in KNOBS if KNOBS[k]))
def test_a_knob_has_no_effect_at_zero(test_board, nominal_digest, knob):
    """The knobs that need companions to act: at zero, with their companions set, the rig is the nominal one."""
    cfg = dataclasses.replace(NOMINAL, **{knob: _zero(knob)}, **KNOBS[knob])
    assert cfg != NOMINAL and _digest(cfg, test_board) == nominal_digest


# --- the mechanisms -------------------------------------------------------------------------


def _box(**extra):
    raw = {
        "name": "box", "board": {"width": 0.276, "height": 0.231},
        "ball_radius": 0.006, "hole_radius": 0.0075, "wall_half_thickness": 0.0025,
        "walls_h": [], "walls_v": [], "holes": [], "waypoints": [[-0.1, -0.05], [-0.1, -0.08]],
    }
    raw.update(extra)
    return from_dict(raw)


def _physics(cfg, truth: Truth | None = None, n: int = 1, board=None):
    ph = BallPhysics(board or _box(), cfg, n=n)
    if truth is not None:
        ph.set_truth(truth)
    return ph


def test_the_true_gain_sets_the_ball_acceleration():
    base = nominal_truth(FLAT)
    faster = dataclasses.replace(base, model=dataclasses.replace(FLAT.model, rolling_factor=np.array([[1.1 * FLAT.model.rolling_factor]])))
    speeds = []
    for truth in (base, faster):
        ph = _physics(FLAT, truth)
        ph.place(0, np.zeros(2), tilt=np.array([[0.05, 0.0]]))
        for _ in range(5):
            ph.step(np.zeros((1, 2)))
        speeds.append(ph.vel[0, 0])
    assert speeds[1] / speeds[0] == pytest.approx(1.1, rel=0.02)


def test_the_true_lag_sets_the_actuator_response():
    slow = dataclasses.replace(nominal_truth(FLAT), lag_s=np.array([[0.036, 0.076]]))
    rates = []
    for truth in (nominal_truth(FLAT), slow):
        ph = _physics(FLAT, truth)
        ph.place(0, np.zeros(2))
        ph.step(np.array([[1.0, 1.0]]))
        rates.append(ph.rate[0].copy())
    dt = FLAT.dt
    np.testing.assert_allclose(rates[0], 1 - np.exp(-dt / np.array([FLAT.lag_alpha_s, FLAT.lag_beta_s])), rtol=1e-9)
    np.testing.assert_allclose(rates[1], 1 - np.exp(-dt / np.array([0.036, 0.076])), rtol=1e-9)


def test_a_tilt_offset_rolls_a_ball_off_a_level_board():
    offset = math.radians(0.2)
    truth = dataclasses.replace(nominal_truth(FLAT), tilt_offset=np.array([[offset, -offset]]))
    ph = _physics(FLAT, truth)
    ph.place(0, np.zeros(2))
    for _ in range(10):  # level actuators, held
        ph.step(np.zeros((1, 2)))
    assert np.all(ph.tilt == 0.0)
    assert ph.vel[0, 0] > 0 > ph.vel[0, 1]
    assert ph.vel[0, 0] == pytest.approx(-ph.vel[0, 1], rel=1e-9)


def test_backlash_holds_the_board_while_the_servo_moves_within_its_play():
    play = math.radians(0.2)
    truth = dataclasses.replace(nominal_truth(FLAT), backlash=np.array([[play, play]]))
    ph = _physics(FLAT, truth)
    ph.place(0, np.zeros(2))
    for k in range(20):
        ph.step(np.array([[0.5 if k < 3 else 0.0, 0.0]]))  # take up the play, drag the board along, stop
    np.testing.assert_allclose(ph.board[0, 0], ph.tilt[0, 0] - play / 2, atol=1e-12)
    held, top = ph.board[0, 0], ph.tilt[0, 0]
    for _ in range(2):
        ph.step(np.array([[-0.05, 0.0]]))  # a small reversal, within the play
    assert top - play < ph.tilt[0, 0] < top - 1e-4
    assert ph.board[0, 0] == held


def test_wall_friction_slows_a_ball_sliding_along_a_wall_by_mu_times_the_pressing_force():
    board = _box(walls_h=[[-0.13, 0.13, 0.0]])
    beta = math.radians(3.0)
    y = -(board.ball_radius + board.wall_half_thickness)
    speeds = []
    for mu in (0.0, 0.3):
        cfg = dataclasses.replace(FLAT, wall_friction=mu, restitution=0.0)
        ph = _physics(cfg, board=board)
        ph.place(0, np.array([-0.1, y]), vel=np.array([[0.1, 0.0]]), tilt=np.array([[0.0, beta]]))
        for _ in range(20):
            ph.step(np.zeros((1, 2)))
        speeds.append(ph.vel[0, 0])
    assert ph.pos[0, 1] == pytest.approx(y, abs=1e-6)  # still pressed against the wall
    extra_decel = (speeds[0] - speeds[1]) / (20 * FLAT.dt)
    assert extra_decel == pytest.approx(0.3 * FLAT.model.gain * math.sin(beta), rel=0.15)


def test_friction_never_reverses_the_tangential_velocity_or_adds_energy():
    rng = np.random.default_rng(0)
    n = 500
    pos = rng.uniform(-0.01, 0.01, (n, 2))
    vel = rng.normal(0, 0.3, (n, 2))
    lo, hi = np.full((n, 1, 2), [-0.02, -0.0025]), np.full((n, 1, 2), [0.02, 0.0025])
    before = vel.copy()
    resolve_contacts(pos, vel, lo, hi, 0.006, np.array([0.13, 0.11]), 0.4, friction=1.0)
    assert np.all((vel**2).sum(axis=1) <= (before**2).sum(axis=1) + 1e-15)
    # Walls along x: the tangential axis is x; friction slows it but never flips its sign.
    assert np.all(before[:, 0] * vel[:, 0] >= 0)


def test_tilt_latency_reads_the_actuator_angle_that_much_earlier(test_board):
    cfg = dataclasses.replace(NOMINAL, tilt_noise_deg=0.0, tilt_latency_s=NOMINAL.dt)
    rig = SimRig(test_board, cfg)
    rig.reset(0)
    rig.step(np.array([1.0, -1.0]))
    before = rig.physics.tilt.copy()
    rig.step(np.array([1.0, -1.0]))
    _, tilt = rig._measure()
    np.testing.assert_allclose(tilt, before, atol=1e-15)  # one period late: the angle of the step before
    half = SimRig(test_board, dataclasses.replace(cfg, tilt_latency_s=NOMINAL.dt / 2))
    half.reset(0)
    half.step(np.array([1.0, -1.0]))
    half.step(np.array([1.0, -1.0]))
    _, tilt = half._measure()
    assert np.all(np.abs(tilt) < np.abs(half.physics.tilt)) and np.all(np.abs(tilt) > np.abs(before))


def test_camera_jitter_sees_the_ball_between_its_positions_of_the_last_two_periods(test_board):
    cfg = dataclasses.replace(NOMINAL, position_noise_m=0.0, camera_jitter_s=0.004)
    rig = SimRig(test_board, cfg, n=64)
    rig.reset(0)
    rig.physics.vel[:] = [0.1, 0.0]
    for _ in range(3):
        rig.step(np.zeros((64, 2)))
    pos, _ = rig._measure()
    xs = np.stack([rig.physics.pos[:, 0], rig._last_pos[:, 0], rig._prev_pos[:, 0]])
    assert np.all(pos[:, 0] >= xs.min(axis=0) - 1e-15) and np.all(pos[:, 0] <= xs.max(axis=0) + 1e-15)
    offsets = (rig._last_pos[:, 0] - pos[:, 0]) / (rig._last_pos[:, 0] - rig._prev_pos[:, 0])
    assert np.std(offsets) * cfg.dt == pytest.approx(0.004, rel=0.3)  # the jitter, in periods of travel


def test_lost_frames_are_predicted_through_and_the_estimate_stays_good(test_board):
    from actors.baseline import BaselineController

    cfg = dataclasses.replace(NOMINAL, frame_drop_prob=0.2)
    rig = SimRig(test_board, cfg, n=2)
    ctrl = BaselineController(test_board, cfg.model)
    obs = rig.reset(1)
    errors = []
    while obs.running.all() and obs.step < 600:
        obs = rig.step(ctrl.act_batch(obs.estimate, obs.waypoint, obs.step))
        if obs.step > 20:
            errors.append(obs.estimate - rig.true_state)
    assert 0.1 < rig.frames_lost / obs.step < 0.3
    rms = np.sqrt((np.array(errors) ** 2).mean(axis=(0, 1)))
    assert np.all(rms[:2] < 1.0e-3) and np.all(rms[2:4] < 15e-3)


def test_the_filter_ignores_the_position_of_a_lost_frame():
    kf = KalmanFilter(NOMINAL.model, NOMINAL.dt, 1e-3, math.radians(0.25))
    kf.reset(np.zeros((1, 2)), np.zeros((1, 2)))
    for _ in range(300):
        kf.update(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)))
    est = kf.update(np.full((1, 2), np.nan), np.zeros((1, 2)), np.zeros((1, 2)), camera=False)
    assert np.all(np.isfinite(est))
    assert kf.p is not None  # carried covariance after the lost frame
    for _ in range(300):
        kf.update(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)))
    assert kf.p is None  # back on the steady gain


def test_each_board_gets_its_own_surface_and_keeps_it():
    brio, test = layout.load("brio"), layout.load("test")
    cfg = dataclasses.replace(NOMINAL, surface_from_board=True)
    pts = np.random.default_rng(0).uniform(-0.1, 0.1, (200, 2))
    a, b, a2 = build_surface(brio, cfg), build_surface(test, cfg), build_surface(brio, cfg)
    assert not np.allclose(a.slope(pts), b.slope(pts))
    np.testing.assert_array_equal(a.slope(pts), a2.slope(pts))
    # Without it every board has the field of the seed alone (the nominal rig).
    old = HeightField(math.radians(NOMINAL.surface_deg), NOMINAL.surface_wavelength_m, NOMINAL.surface_seed)
    np.testing.assert_array_equal(build_surface(brio, NOMINAL).slope(pts), old.slope(pts))
    np.testing.assert_array_equal(build_surface(test, NOMINAL).slope(pts), old.slope(pts))


def test_the_board_digest_is_of_the_geometry_not_the_name():
    test = layout.load("test")
    raw = {"name": "renamed", "board": {"width": test.width, "height": test.height}, "ball_radius": test.ball_radius,
           "hole_radius": test.hole_radius, "wall_half_thickness": test.wall_half_thickness,
           "walls_h": test.walls_h.tolist(), "walls_v": test.walls_v.tolist(), "holes": test.holes.tolist(),
           "waypoints": test.waypoints.tolist()}
    assert board_digest(from_dict(raw)) == board_digest(test)
    raw["holes"][0][0] += 0.001
    assert board_digest(from_dict(raw)) != board_digest(test)


@pytest.mark.parametrize("kind", ["waves", "dents"])
def test_the_slope_is_the_gradient_of_the_height(kind):
    half = np.array([0.138, 0.1155])
    field = (HeightField(math.radians(0.4), 0.04, 3) if kind == "waves"
             else Dents(12, math.radians(0.6), 0.012, half, 3))
    pts = np.random.default_rng(1).uniform(-half, half, (300, 2))
    e = 1e-6
    grad = np.stack([(field.height(pts + [e, 0]) - field.height(pts - [e, 0])) / (2 * e),
                     (field.height(pts + [0, e]) - field.height(pts - [0, e])) / (2 * e)], axis=1)
    np.testing.assert_allclose(field.slope(pts), grad, atol=1e-7)
    assert np.abs(field.slope(pts)).max() <= field.max_slope


def test_dents_have_their_documented_steepest_slope():
    half = np.array([0.138, 0.1155])
    dents = Dents(1, math.radians(0.6), 0.012, half, 0)
    c = dents.centres[0]
    ring = c + 0.012 * np.stack([np.cos(np.linspace(0, 6, 50)), np.sin(np.linspace(0, 6, 50))], axis=1)
    steepest = np.degrees(np.linalg.norm(dents.slope(ring), axis=1))
    assert 0.3 - 1e-9 <= steepest.min() and steepest.max() <= 0.6 + 1e-9
    assert np.ptp(steepest) < 1e-9  # the same all around, at one radius


def test_the_closed_form_backlash_equals_the_play_recursion():
    """The physics' closed form against the recursion it replaces, on random commands and lags."""
    rng = np.random.default_rng(4)
    n = 300
    truth = Truth(model=FLAT.model, lag_s=rng.uniform(0.01, 0.05, (n, 2)), tilt_offset=None,
                  backlash=np.radians(rng.uniform(0.05, 0.5, (n, 2))))
    ph = _physics(FLAT, truth, n=n)
    ph.place(slice(None), np.zeros((n, 2)))
    for _ in range(40):
        start, rate, board = ph.tilt.copy(), ph.rate.copy(), ph.board.copy()
        u = rng.normal(0, 1.0, (n, 2))
        tilts, _ = ph._actuators(np.clip(u, -1.5, 1.5), rate, start, FLAT.dt / FLAT.substeps, FLAT.substeps, slice(None))
        expected = np.empty_like(tilts)
        b = board
        for k in range(len(tilts)):
            b = np.clip(b, tilts[k] - truth.backlash / 2, tilts[k] + truth.backlash / 2)
            expected[k] = b
        ph.step(u)
        np.testing.assert_array_equal(ph.board, expected[-1])
