import numpy as np
import pytest

from actors.baseline import BaselineController
from actors.rig import SimRig
from actors.rig_config import RigConfig


@pytest.fixture(scope="module")
def errors(test_board):
    """Estimate minus truth over closed-loop episodes on the default rig."""
    rig = SimRig(test_board, RigConfig())
    ctrl = BaselineController(test_board)
    errs = []
    for seed in range(2):
        obs = rig.reset(seed)
        while obs.running[0]:
            obs = rig.step(ctrl.act_batch(obs.estimate, obs.waypoint, obs.step))
            if obs.step > 20:  # past the filter's start-up
                errs.append(obs.estimate[0] - rig.true_state[0])
    return np.array(errs)


def test_kalman_error_within_documented_bounds(errors):
    rms = np.sqrt((errors**2).mean(axis=0))
    assert np.all(rms[0:2] < 0.8e-3)
    assert np.all(rms[2:4] < 10e-3)
    assert np.all(np.degrees(rms[4:6]) < 0.22)


def test_kalman_is_unbiased(errors):
    mean = np.abs(errors.mean(axis=0))
    assert np.all(mean[0:2] < 0.2e-3)
    assert np.all(mean[2:4] < 2e-3)


def test_kalman_beats_the_raw_measurement(errors):
    cfg = RigConfig()
    rms = np.sqrt((errors**2).mean(axis=0))
    assert np.all(rms[0:2] < cfg.position_noise_m)
    assert np.all(np.degrees(rms[4:6]) < cfg.tilt_noise_deg)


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
