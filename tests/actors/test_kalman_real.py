"""The filter's accuracy under the ``real`` preset (documented in actors/sim/kalman.py).

The filter knows only the nominal rig. Under ``real`` the board's unknown
slopes (surface, dents, the tilt offset) can hold the ball while the tilt says
it rolls, and the estimate's velocity is then off; the bounds below hold the
measured figures with a margin, on the same protocol as the nominal ones
(tests/actors/test_kalman.py: baseline controller, ``test`` board, seeds 0-1).
"""
import numpy as np
import pytest

from actors.sim import presets
from actors.baseline import BaselineController
from actors.sim.rig import SimRig


@pytest.fixture(scope="module")
def errors(test_board):
    rig = SimRig(test_board, presets.REAL)
    ctrl = BaselineController(test_board, presets.REAL.model)
    errs = []
    for seed in range(2):
        obs = rig.reset(seed)
        while obs.running[0]:
            obs = rig.step(ctrl.act_batch(obs.estimate, obs.waypoint, obs.step))
            if obs.step > 20:  # past the filter's start-up
                errs.append(obs.estimate[0] - rig.true_state[0])
    return np.array(errs)


def test_kalman_error_under_real_within_documented_bounds(errors):
    rms = np.sqrt((errors**2).mean(axis=0))
    assert np.all(rms[0:2] < 1.0e-3)
    assert np.all(rms[2:4] < 13e-3)
    assert np.all(np.degrees(rms[4:6]) < 0.21)


def test_kalman_under_real_is_nearly_unbiased(errors):
    mean = np.abs(errors.mean(axis=0))
    assert np.all(mean[0:2] < 0.35e-3)
    assert np.all(mean[2:4] < 6e-3)


def test_kalman_under_real_still_beats_the_raw_measurements(errors):
    rms = np.sqrt((errors**2).mean(axis=0))
    assert np.all(rms[0:2] < presets.REAL.position_noise_m)
    assert np.all(np.degrees(rms[4:6]) < presets.REAL.tilt_noise_deg)


def test_the_real_rig_is_harder_on_the_filter_than_the_nominal_one(test_board, errors):
    rig = SimRig(test_board, presets.NOMINAL)
    ctrl = BaselineController(test_board)
    errs = []
    obs = rig.reset(0)
    while obs.running[0]:
        obs = rig.step(ctrl.act_batch(obs.estimate, obs.waypoint, obs.step))
        if obs.step > 20:
            errs.append(obs.estimate[0] - rig.true_state[0])
    nominal = np.sqrt((np.array(errs) ** 2).mean(axis=0))
    real = np.sqrt((errors**2).mean(axis=0))
    assert real[2:4].max() > 1.3 * nominal[2:4].max()
