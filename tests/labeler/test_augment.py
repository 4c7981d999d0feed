"""The dataset method, step by step, and the whole of it on a synthetic run."""
from __future__ import annotations

import numpy as np
import pytest

from labeler.offline import augment as aug
from labeler.offline.augment import AugmentConfig, AugmentError
from tests.offline_data import synthetic_run


def test_smoothing_is_a_centred_mean_that_drops_half_a_window_at_each_end():
    t = np.arange(100, dtype=float)
    samples = np.stack([t, t**2, np.ones(100), t, t, t], axis=1)
    out = aug.smooth(samples, 10)
    assert out.shape == (90, 6)
    np.testing.assert_allclose(out[0], samples[:10].mean(axis=0))
    np.testing.assert_allclose(out[-1], samples[89:99].mean(axis=0))
    np.testing.assert_allclose(out[:, 0], t[5:95] - 0.5)  # centred on row i + 5 (half a sample early: an even window)
    with pytest.raises(AugmentError, match="smoothing window"):
        aug.smooth(samples[:10], 10)


def test_resampling_spaces_points_evenly_and_an_inserted_midpoint_is_the_mean_of_its_neighbours():
    x = np.array([0.0, 0.002, 0.0025, 0.007])  # uneven steps along x: a gap of 2 spacings, a short one, a long one
    points = np.stack([x, np.zeros(4), np.array([1.0, 3.0, 5.0, 7.0]), np.zeros(4), np.zeros(4), np.zeros(4)], axis=1)
    out = aug.resample(points, 0.001)
    np.testing.assert_allclose(np.diff(out[:, 0]), 0.001)
    assert len(out) == 8 and out[-1, 0] == pytest.approx(0.007)
    assert out[1, 2] == pytest.approx((1.0 + 3.0) / 2)  # inserted half-way between the first two samples


def test_a_ball_at_rest_adds_no_arc_length():
    points = np.zeros((6, 6))
    points[:, 0] = [0.0, 0.001, 0.001, 0.001, 0.002, 0.003]
    out = aug.resample(points, 0.001)
    np.testing.assert_allclose(out[:, 0], [0.0, 0.001, 0.002, 0.003])


def test_normals_point_left_of_the_direction_of_travel():
    path = np.stack([np.linspace(0, 0.01, 5), np.zeros(5)], axis=1)
    np.testing.assert_allclose(aug.normals(path), np.tile([0.0, 1.0], (5, 1)))
    np.testing.assert_allclose(aug.normals(path[::-1]), np.tile([0.0, -1.0], (5, 1)))


def test_bounds_lie_on_the_normal_and_steer_velocity_and_tilt_back_towards_the_path():
    path = np.zeros((3, 6))
    path[:, 0] = [0.0, 0.001, 0.002]
    path[:, 2] = 0.05
    normal = aug.normals(path[:, :2])  # +y
    b = aug.tube_bounds(path, normal, 0.01, velocity_weight=0.02, tilt_weight=0.004)
    assert b.shape == (3, 2, 6)
    np.testing.assert_allclose(b[:, 0, 1], 0.01)   # left bound at +y
    np.testing.assert_allclose(b[:, 1, 1], -0.01)  # right bound at -y
    np.testing.assert_allclose(b[:, 0, 2:4], [[0.05, -0.02]] * 3)  # rolling back down towards the path
    np.testing.assert_allclose(b[:, 1, 2:4], [[0.05, 0.02]] * 3)
    np.testing.assert_allclose(b[:, 0, 4:6], [[0.0, -0.004]] * 3)  # tilted to roll it back (negative beta: towards -y)
    np.testing.assert_allclose(b[:, 1, 4:6], [[0.0, 0.004]] * 3)


def test_the_tube_is_filled_linearly_from_one_bound_to_the_other():
    bounds = np.zeros((2, 2, 6))
    bounds[:, 0] = 1.0
    bounds[:, 1] = -1.0
    tube = aug.fill_tube(bounds, 5)
    assert tube.shape == (2, 5, 6)
    np.testing.assert_allclose(tube[0, :, 0], [1.0, 0.5, 0.0, -0.5, -1.0])


@pytest.mark.parametrize("value, expected", [(0.0, -0.5), (0.4, -0.5), (0.8, -0.8), (1.5, -1.5), (-0.7, -0.3)])
def test_the_noise_range_is_centred_and_shifted_near_the_ends(value, expected):
    assert aug.noise_range_start(np.array([value]), np.array([1.0]), 1.0)[0] == pytest.approx(expected)


def test_noisy_values_stay_within_plus_minus_delta_and_fill_their_range():
    rng = np.random.default_rng(3)
    delta = np.array([0.05, 0.04, 0.016, 0.01])
    states = np.zeros((200, 6))
    states[:, 2:6] = rng.uniform(-1.3, 1.3, (200, 4)) * delta  # some beyond Delta (the bounds add the steering)
    copies = aug.noisy_copies(states, 50, delta, 1.0, rng)
    assert copies.shape == (200, 50, 6)
    noisy = copies[:, :, 2:6]
    assert np.all(np.abs(noisy) <= delta + 1e-12)
    np.testing.assert_array_equal(copies[:, :, :2], 0.0)  # positions are not noised
    spread = noisy.max(axis=1) - noisy.min(axis=1)
    assert np.all(spread > 0.8 * delta) and np.all(spread <= delta + 1e-12)  # span Delta


def test_correlated_noise_draws_velocity_and_tilt_of_an_axis_together():
    rng = np.random.default_rng(0)
    delta = np.array([0.05, 0.05, 0.01, 0.01])
    states = np.zeros((10, 6))
    quantile = lambda c, col: (c[:, :, col] - aug.noise_range_start(states[:, 2:6], delta, 1.0)[:, None, col - 2]) / delta[col - 2]  # noqa: E731
    together = aug.noisy_copies(states, 20, delta, 1.0, rng, correlated=True)
    np.testing.assert_allclose(quantile(together, 2), quantile(together, 4))  # vx with alpha
    np.testing.assert_allclose(quantile(together, 3), quantile(together, 5))  # vy with beta
    apart = aug.noisy_copies(states, 20, delta, 1.0, rng)
    assert np.abs(quantile(apart, 2) - quantile(apart, 4)).max() > 0.1


def test_waypoints_along_the_path_only_go_up(test_board):
    run = synthetic_run(test_board)
    wp = aug.path_waypoints(test_board, run[::10, :2])
    assert wp[0] == 0 and np.all(np.diff(wp) >= 0) and wp[-1] >= len(test_board.waypoints) - 2


def test_the_method_numbers_its_states_along_the_path(test_board):
    cfg = AugmentConfig(window=10, across=5, copies=4)
    tube = aug.augment(synthetic_run(test_board), test_board, cfg)
    n = tube.path_points * 5 * 4
    assert tube.states.shape == (n, 6) and tube.states.dtype == np.float32
    assert np.all(np.diff(tube.path) >= 0) and np.all(np.diff(tube.waypoints) >= 0)
    # State (point p, across k, copy j) has id (p * across + k) * copies + j; copies share the position.
    p, k = 7, 4
    ids = (p * 5 + k) * 4 + np.arange(4)
    np.testing.assert_allclose(tube.states[ids, :2], np.repeat(tube.bounds[p, 1:2, :2], 4, axis=0), atol=1e-6)
    centre = (p * 5 + 2) * 4
    np.testing.assert_allclose(tube.states[centre, :2], tube.nominal[p, :2], atol=1e-6)
    half = np.linalg.norm(tube.bounds[:, 0, :2] - tube.nominal[:, :2], axis=1)
    np.testing.assert_allclose(half, 1.7 * test_board.ball_radius, rtol=1e-6)
    assert np.all(np.abs(tube.states[:, 2:6]) <= tube.delta + 1e-6)


def test_default_parameters_are_the_methods():
    c = AugmentConfig()
    assert (c.window, c.spacing_mm, c.tube_radii, c.copies) == (50, 1.0, 1.7, 50)


@pytest.mark.parametrize("field, value, hint", [("window", 7, "even"), ("across", 1, "two bounds"), ("copies", 0, "copies"),
                                                ("spacing_mm", 0.0, "spacing_mm"), ("noise_span", 3.0, "wider")])
def test_bad_parameters_are_refused_with_the_reason(field, value, hint):
    with pytest.raises(ValueError, match=hint):
        AugmentConfig(**{field: value})


def test_a_run_that_never_moves_is_refused(test_board):
    still = np.zeros((200, 6))
    with pytest.raises(AugmentError, match="less than one spacing"):
        aug.augment(still, test_board, AugmentConfig(window=10))


def test_dropping_the_states_in_holes_keeps_the_rest_in_order(test_board):
    run = synthetic_run(test_board)
    full = aug.augment(run, test_board, AugmentConfig(window=10, across=7, copies=2, tube_radii=4.0))
    kept = aug.augment(run, test_board, AugmentConfig(window=10, across=7, copies=2, tube_radii=4.0, drop_in_holes=True))
    inside = aug.in_holes(test_board, full.states[:, :2].astype(float))
    assert inside.any() and not aug.in_holes(test_board, kept.states[:, :2].astype(float)).any()
    np.testing.assert_array_equal(kept.states, full.states[~inside])  # the same noise: each state keeps its draws
    np.testing.assert_array_equal(kept.path, full.path[~inside])
    np.testing.assert_array_equal(kept.waypoints, full.waypoints[~inside])
