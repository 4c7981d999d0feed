"""The rig's true parameters: drawn per episode in their ranges, reproducibly, and kept from controllers."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from actors.sim import presets
from actors.sim.mismatch import draw_truth, has_mismatch, nominal_truth, truth_rng
from actors.sim.rig import SimRig
from actors.sim.config import RigConfig

REAL = presets.REAL


def test_nominal_draws_nothing():
    truth = draw_truth(presets.NOMINAL, 4, truth_rng(0))
    assert truth.nominal
    assert truth.model is presets.NOMINAL.model
    assert truth.tilt_offset is None and truth.backlash is None
    np.testing.assert_array_equal(truth.lag_s, [presets.NOMINAL.lag_alpha_s, presets.NOMINAL.lag_beta_s])


def test_draws_are_reproducible_by_seed_and_differ_between_seeds():
    a, b, c = (draw_truth(REAL, 8, truth_rng(s)) for s in (3, 3, 4))
    for x, y in ((a, b),):
        np.testing.assert_array_equal(x.model.damping, y.model.damping)
        np.testing.assert_array_equal(x.lag_s, y.lag_s)
        np.testing.assert_array_equal(x.tilt_offset, y.tilt_offset)
        np.testing.assert_array_equal(x.backlash, y.backlash)
    assert not np.array_equal(a.model.damping, c.model.damping)
    assert not np.array_equal(a.tilt_offset, c.tilt_offset)


def test_draws_lie_in_their_documented_ranges():
    truth = draw_truth(REAL, 2000, truth_rng(0))
    m, c = REAL.model, REAL
    for name, spread in (("damping", c.mismatch_damping), ("rolling_resistance", c.mismatch_rolling_resistance),
                         ("rolling_factor", c.mismatch_gain)):
        ratio = getattr(truth.model, name) / getattr(m, name)
        assert ratio.shape == (2000, 1)
        assert ratio.min() >= 1 - spread and ratio.max() <= 1 + spread
        assert ratio.min() < 1 - 0.9 * spread and ratio.max() > 1 + 0.9 * spread  # the range is used
    lag = truth.lag_s / [c.lag_alpha_s, c.lag_beta_s]
    assert lag.min() >= 1 - c.mismatch_lag and lag.max() <= 1 + c.mismatch_lag
    offset = np.degrees(np.abs(truth.tilt_offset))
    assert offset.max() <= c.tilt_offset_deg and offset.max() > 0.9 * c.tilt_offset_deg
    play = np.degrees(truth.backlash)
    assert play.min() >= 0.5 * c.backlash_deg and play.max() <= c.backlash_deg
    # Fields that are not drawn stay nominal.
    assert truth.model.gravity == m.gravity and truth.model.rate_max == m.rate_max


@pytest.mark.parametrize("knob", ["mismatch_damping", "mismatch_rolling_resistance", "mismatch_gain", "mismatch_lag",
                                  "tilt_offset_deg", "backlash_deg"])
def test_each_mismatch_knob_draws_only_its_own_parameter(knob):
    cfg = dataclasses.replace(presets.NOMINAL, **{knob: getattr(REAL, knob)})
    assert has_mismatch(cfg)
    truth = draw_truth(cfg, 16, truth_rng(1))
    nominal = nominal_truth(cfg)
    changed = {
        "mismatch_damping": not np.allclose(truth.model.damping, cfg.model.damping),
        "mismatch_rolling_resistance": not np.allclose(truth.model.rolling_resistance, cfg.model.rolling_resistance),
        "mismatch_gain": not np.allclose(truth.model.rolling_factor, cfg.model.rolling_factor),
        "mismatch_lag": not np.allclose(truth.lag_s, nominal.lag_s),
        "tilt_offset_deg": truth.tilt_offset is not None,
        "backlash_deg": truth.backlash is not None,
    }
    assert [k for k, v in changed.items() if v] == [knob]


def test_one_knob_does_not_change_the_draws_of_another():
    only_damping = dataclasses.replace(presets.NOMINAL, mismatch_damping=0.3)
    both = dataclasses.replace(only_damping, mismatch_gain=0.1)
    a = draw_truth(only_damping, 8, truth_rng(5))
    b = draw_truth(both, 8, truth_rng(5))
    np.testing.assert_array_equal(a.model.damping, b.model.damping)


def test_the_rig_draws_per_episode_and_keeps_its_config_nominal(test_board):
    rig = SimRig(test_board, REAL)
    rig.reset(0)
    first = rig.truth.model.damping.copy()
    rig.reset(1)
    assert not np.array_equal(first, rig.truth.model.damping)
    rig.reset(0)
    np.testing.assert_array_equal(first, rig.truth.model.damping)
    # What controllers are built from stays nominal: the config's model and the filter's.
    assert rig.config.model == RigConfig().model
    assert not np.allclose(rig.truth.model.damping, rig.config.model.damping)


def test_real_episodes_are_reproducible_by_seed(test_board):
    from actors.baseline import BaselineController
    from actors.episode import run_episode

    cfg = dataclasses.replace(REAL, timeout_s=4.0)
    ctrl = BaselineController(test_board, cfg.model)
    a = run_episode(SimRig(test_board, cfg), ctrl, 7, record=True)
    b = run_episode(SimRig(test_board, cfg), ctrl, 7, record=True)
    c = run_episode(SimRig(test_board, cfg), ctrl, 8, record=True)
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    assert not np.array_equal(a.trajectory[:100], c.trajectory[:100])


def test_a_vectorised_rig_runs_balls_with_their_own_truth_until_some_stop(test_board):
    """Per-ball parameters follow the balls still running (the subset path of the physics)."""
    rig = SimRig(test_board, dataclasses.replace(REAL, timeout_s=3.0), n=6)
    obs = rig.reset(2)
    rig.physics.alive[[1, 4]] = False  # two balls stop early
    for _ in range(60):
        obs = rig.step(np.tile([0.3, -0.2], (6, 1)))
    assert np.all(np.isfinite(obs.estimate))
    moved = np.linalg.norm(rig.true_state[:, :2] - test_board.start, axis=1)
    assert moved[[0, 2, 3, 5]].min() > 1e-3
