import numpy as np
import pytest

from actors.baseline import BaselineController
from actors.sim.rig import SimRig
from actors.sim.config import RigConfig


@pytest.fixture(scope="module")
def run(test_board):
    """Estimate minus truth over closed-loop episodes on the default rig, and how far the
    ball moved in each frame (what one frame of camera latency puts into a raw measurement)."""
    rig = SimRig(test_board, RigConfig())
    ctrl = BaselineController(test_board)
    errs, moved = [], []
    for seed in range(2):
        obs = rig.reset(seed)
        before = rig.true_state[0].copy()
        while obs.running[0]:
            obs = rig.step(ctrl.act_batch(obs.estimate, obs.waypoint, obs.step))
            now = rig.true_state[0].copy()
            if obs.step > 20:  # past the filter's start-up
                errs.append(obs.estimate[0] - now)
                moved.append(now - before)
            before = now
    return np.array(errs), np.array(moved)


@pytest.fixture(scope="module")
def errors(run):
    return run[0]


def test_kalman_error_within_documented_bounds(errors):
    rms = np.sqrt((errors**2).mean(axis=0))
    assert np.all(rms[0:2] < 0.8e-3)
    assert np.all(rms[2:4] < 10e-3)
    assert np.all(np.degrees(rms[4:6]) < 0.22)


def test_kalman_is_unbiased(errors):
    mean = np.abs(errors.mean(axis=0))
    assert np.all(mean[0:2] < 0.2e-3)
    assert np.all(mean[2:4] < 2e-3)


def test_kalman_beats_the_raw_measurement(run):
    """Against what the sensors alone give on the same episodes: the camera's position is a
    frame old and noisy, its velocity a difference of two such positions, the tilt noisy."""
    errors, moved = run
    cfg = RigConfig()
    rms = np.sqrt((errors**2).mean(axis=0))
    raw_position = np.sqrt(cfg.position_noise_m**2 + (moved[:, 0:2] ** 2).mean(axis=0))
    raw_velocity = np.sqrt(2.0) * cfg.position_noise_m / cfg.dt
    # The filter halves the camera's error (measured: 0.57 mm against 1.03-1.13 mm) ...
    assert np.all(rms[0:2] < 0.65 * raw_position)
    # ... is ten times better than differencing frames (measured: 5 mm/s against 78 mm/s) ...
    assert np.all(rms[2:4] < 0.1 * raw_velocity)
    # ... and cuts the tilt sensor's noise by a fifth and more (measured: 0.175 against 0.25 degrees).
    assert np.all(np.degrees(rms[4:6]) < 0.8 * cfg.tilt_noise_deg)


def test_a_ball_pinned_against_a_wall_is_estimated_at_the_wall_at_rest(test_board):
    """The filter's model has no walls; the rig keeps its estimate out of them."""
    rig = SimRig(test_board, RigConfig(surface_deg=0.0))
    rig.reset(0, positions=np.array([[-0.05, -0.02]]))  # below the wall at y = 0
    errs = []
    for k in range(150):
        obs = rig.step(np.array([0.0, 1.0]) if k < 20 else np.zeros(2))  # tilt +beta: roll into the wall, hold
        if k > 60:
            errs.append(obs.estimate[0] - rig.true_state[0])
    truth = rig.true_state[0]
    assert truth[1] == pytest.approx(-test_board.wall_half_thickness - test_board.ball_radius, abs=1e-6)  # pinned
    errs = np.array(errs)
    # Without the constraint: 7 mm inside the wall and 9 cm/s RMS of made-up velocity.
    assert np.abs(errs[:, 1]).max() < 2e-3
    assert np.sqrt((errs[:, 3] ** 2).mean()) < 0.02
    assert np.abs(errs[:, 3]).max() < 0.05


def test_carried_covariances_are_remembered_within_a_bound_and_answer_alike(monkeypatch):
    """Lost frames at random branch the carried covariances without end: the memo keeps the most recent few and
    the estimates are those of a filter that remembers nothing."""
    from actors.sim import kalman

    monkeypatch.setattr(kalman, "MEMO_ENTRIES", 64)
    config = RigConfig()
    filters = [kalman.KalmanFilter(config.model, config.dt, config.position_noise_m, np.radians(config.tilt_noise_deg))
               for _ in range(2)]
    rng = np.random.default_rng(0)
    for f in filters:
        f.reset(np.zeros((3, 2)), np.zeros((3, 2)))
    for step in range(3000):
        camera = bool(rng.random() > 0.15)
        position, tilt, command = rng.normal(0, 1e-3, (3, 2)), rng.normal(0, 1e-3, (3, 2)), rng.normal(0, 0.1, (3, 2))
        estimates = [f.update(position, tilt, command, camera=camera).copy() for f in filters]
        filters[1]._memo.clear()  # the second remembers nothing
        np.testing.assert_array_equal(estimates[0], estimates[1])
    assert len(filters[0]._memo) == 64
