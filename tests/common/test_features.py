"""The network's input sets: the same numbers in the learner (batch) and the actor (one state)."""
import json

import numpy as np
import pytest

from common import features, layout as layouts
from common.files import modelfile
from common.features import Features
from common.files.modelfile import Architecture, ModelMeta


@pytest.fixture(scope="module")
def brio():
    return layouts.load("brio")


def _states(lay, n, seed=0):
    rng = np.random.default_rng(seed)
    at = rng.integers(0, len(lay.waypoints), n)
    pos = lay.waypoints[at] + rng.normal(0, 0.01, (n, 2))
    rest = rng.normal(0, [0.05, 0.05, 0.02, 0.02], (n, 4))
    return np.concatenate([pos, rest], axis=1).astype(np.float32), at


def test_batch_and_one_state_give_the_same_inputs(brio):
    f = Features(brio, features.PATH)
    states, waypoints = _states(brio, 500)
    waypoints = waypoints.copy()
    waypoints[::5] = -1  # unknown: the whole path
    waypoints[1::7] = len(brio.waypoints) - 1  # the last one: fewer segments ahead
    got = f.batch(states, waypoints)
    one = np.stack([f.one(s, int(w)) for s, w in zip(states, waypoints)])
    assert got.shape == (500, features.dim(features.PATH)) == (500, 14)
    # Two implementations of one arithmetic: equal here, within float32 rounding on any CPU (a wrong input moves by mm).
    np.testing.assert_allclose(got, one, rtol=0, atol=1e-7)
    np.testing.assert_array_equal(got[:, :6], states)


def test_path_inputs_are_the_path_ahead_and_the_nearest_holes_relative_to_the_ball(brio):
    f = Features(brio, features.PATH)
    a, b = brio.waypoints[10], brio.waypoints[11]
    ball = a + 0.25 * (b - a)
    x = f.one(np.array([*ball, 0, 0, 0, 0], np.float32), 10)
    ahead = f.geometry.point_at(np.array([f.geometry.cumulative[10] + 0.25 * np.linalg.norm(b - a) + 0.02]))[0]
    np.testing.assert_allclose(x[6:8], ahead - ball, atol=1e-6)
    d = np.linalg.norm(brio.holes - ball, axis=1)
    np.testing.assert_allclose(x[10:12], brio.holes[np.argmin(d)] - ball, atol=1e-6)
    assert np.linalg.norm(x[12:14]) >= np.linalg.norm(x[10:12])
    # A ball moved by 1 cm sees the hole move the other way: the inputs are relative.
    moved = f.one(np.array([ball[0] + 0.01, ball[1], 0, 0, 0, 0], np.float32), 10)
    np.testing.assert_allclose(moved[10] - x[10], -0.01, atol=1e-6)


def test_a_board_with_too_few_holes_gets_far_ones_and_estimate_is_the_state(brio):
    test = layouts.load("test")
    raw = json.loads(json.dumps(layouts.to_dict(test)))
    raw["holes"] = []
    bare = layouts.from_dict(raw)
    x = Features(bare, features.PATH).one(np.zeros(6, np.float32), 0)
    np.testing.assert_allclose(x[10:], features.NO_HOLE_M, atol=1e-6)
    s = np.arange(6, dtype=np.float32)
    np.testing.assert_array_equal(Features(None, features.ESTIMATE).one(s, 3), s)
    with pytest.raises(ValueError, match="needs the board's layout"):
        Features(None, features.PATH)
    with pytest.raises(ValueError, match="unknown input set"):
        Features(brio, "pixels")


def test_model_files_keep_their_input_set_and_old_files_read_as_the_estimate(tmp_path):
    arch = Architecture(inputs=14, hidden=(8,), features=features.PATH)
    rng = np.random.default_rng(0)
    policy = modelfile.random_policy(arch, np.zeros(14, np.float32), np.ones(14, np.float32),
                                     ModelMeta(board="brio", dataset_size=0), rng)
    back = modelfile.load(modelfile.save(tmp_path / "m.safetensors", policy))
    assert back.architecture == arch
    raw = dict(inputs=6, hidden=[8], outputs=2, activation="relu")  # written before input sets existed
    assert Architecture.from_dict(raw).features == features.ESTIMATE
    with pytest.raises(ValueError, match="has 14 inputs, not 6"):
        Architecture(inputs=6, features=features.PATH)


def test_the_relative_inputs_are_the_same_in_batch_and_one_state_and_name_no_board(brio):
    f = Features(brio, features.RELATIVE)
    states, waypoints = _states(brio, 500, seed=3)
    waypoints = waypoints.copy()
    waypoints[::5] = -1
    got = f.batch(states, waypoints)
    one = np.stack([f.one(s, int(w)) for s, w in zip(states, waypoints)])
    assert got.shape == (500, features.dim(features.RELATIVE)) == (500, 16)
    np.testing.assert_allclose(got, one, rtol=0, atol=1e-7)
    np.testing.assert_array_equal(got[:, :4], states[:, 2:])  # velocity and tilts; no x, y
    # The path 2 and 5 cm ahead and the holes are the path set's, without the absolute position.
    path = Features(brio, features.PATH).batch(states, waypoints)
    np.testing.assert_array_equal(got[:, 6:10], path[:, 6:10])
    np.testing.assert_array_equal(got[:, 12:], path[:, 10:])
    assert features.board_free(features.RELATIVE)
    assert not features.board_free(features.PATH) and not features.board_free(features.ESTIMATE)


def test_the_relative_inputs_do_not_move_with_the_board(brio):
    """The same board shifted by 7 mm, with the ball shifted along: the row is the same (the path set's is not)."""
    from dataclasses import replace

    d = np.array([0.007, -0.004])
    shifted = replace(brio, waypoints=brio.waypoints + d, holes=brio.holes + d,
                      walls_h=brio.walls_h + [d[0], d[0], d[1]], walls_v=brio.walls_v + [d[1], d[1], d[0]])
    states, waypoints = _states(brio, 200, seed=5)
    moved = states.copy()
    moved[:, :2] += d.astype(np.float32)
    here = Features(brio, features.RELATIVE).batch(states, waypoints)
    there = Features(shifted, features.RELATIVE).batch(moved, waypoints)
    np.testing.assert_allclose(here, there, rtol=0, atol=2e-6)
    path_here = Features(brio, features.PATH).batch(states, waypoints)
    assert np.abs(path_here[:, :2] - Features(shifted, features.PATH).batch(moved, waypoints)[:, :2]).max() > 0.003


@pytest.fixture(scope="module")
def hard_mirrored(tmp_path_factory):
    """tools/transform_board.py's copy of the hard board flipped left to right, and the board itself."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    out = tmp_path_factory.mktemp("boards") / "hard-x.json"
    subprocess.run([sys.executable, str(root / "tools" / "transform_board.py"), "cyberrunner_hard", "--mirror", "x",
                    "--out", str(out)], check=True, cwd=root, capture_output=True,
                   env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"})
    return layouts.load("cyberrunner_hard"), layouts.load(out)


def test_a_mirrored_board_gives_the_mirrored_relative_inputs(hard_mirrored):
    """The board flipped left to right: the path and hole offsets flip with it."""
    hard, mirrored = hard_mirrored
    assert mirrored.name == "cyberrunner-hard-mirror-x"
    states, waypoints = _states(hard, 200, seed=9)
    flipped = states.copy()
    flipped[:, 0] *= -1
    here = Features(hard, features.RELATIVE).batch(states, waypoints)
    there = Features(mirrored, features.RELATIVE).batch(flipped, waypoints)
    x_parts = np.arange(4, 16, 2)  # the x of every offset (path points, then holes)
    np.testing.assert_allclose(there[:, x_parts], -here[:, x_parts], atol=2e-6)
    np.testing.assert_allclose(there[:, x_parts + 1], here[:, x_parts + 1], atol=2e-6)


def test_the_wall_inputs_are_the_nearest_wall_points_the_same_in_batch_and_one_state(brio):
    f = Features(brio, features.RELATIVE_WALLS)
    states, waypoints = _states(brio, 300, seed=11)
    got = f.batch(states, waypoints)
    one = np.stack([f.one(s, int(w)) for s, w in zip(states, waypoints)])
    assert got.shape == (300, features.dim(features.RELATIVE_WALLS)) == (300, 20)
    np.testing.assert_allclose(got, one, rtol=0, atol=1e-7)
    np.testing.assert_array_equal(got[:, :16], Features(brio, features.RELATIVE).batch(states, waypoints))
    # The nearest wall point, found by brute force on a fine sampling of every wall and edge.
    from common.features import _wall_rows

    a, d, _ = _wall_rows(brio)
    points = (a[:, None] + np.linspace(0, 1, 2001)[None, :, None] * d[:, None]).reshape(-1, 2)
    for row, s in zip(got[:20], states[:20]):
        dist = np.linalg.norm(points - s[:2].astype(float), axis=1)
        assert abs(np.linalg.norm(row[16:18]) - dist.min()) < 2e-4
        assert np.linalg.norm(row[18:20]) >= np.linalg.norm(row[16:18])
    assert features.board_free(features.RELATIVE_WALLS)


def _batch_and_one(lay, name, n, seed, unknown_every):
    """A set's rows for n states, by batch and one state at a time (every ``unknown_every``-th waypoint unknown):
    the two agree within float32 rounding."""
    f = Features(lay, name)
    states, waypoints = _states(lay, n, seed=seed)
    waypoints = waypoints.copy()
    waypoints[::unknown_every] = -1
    got = f.batch(states, waypoints)
    one = np.stack([f.one(s, int(w)) for s, w in zip(states, waypoints)])
    assert got.shape == (n, features.dim(name))
    np.testing.assert_allclose(got, one, rtol=0, atol=1e-7)
    return f, states, waypoints, got


def _free_distance_by_marching(lay, point, direction, step=5e-6):
    """Independent of the slab test: walk along the ray and stop at the first point inside a wall or off the board."""
    boxes = lay.wall_boxes
    hx, hy = lay.half_extent
    t = np.arange(0.0, features.RAY_MAX_M + step, step)
    q = point[None] + t[:, None] * direction[None]
    blocked = ((q[:, None, :] >= boxes[None, :, :2]) & (q[:, None, :] <= boxes[None, :, 2:])).all(axis=2).any(axis=1)
    blocked |= (np.abs(q[:, 0]) >= hx) | (np.abs(q[:, 1]) >= hy)
    return min(t[np.argmax(blocked)] if blocked.any() else np.inf, features.RAY_MAX_M)


def test_the_ray_inputs_are_the_dense_path_four_holes_and_the_free_distance_to_the_walls():
    hard = layouts.load("cyberrunner_hard")
    f, states, waypoints, got = _batch_and_one(hard, features.RELATIVE_RAYS, 300, seed=13, unknown_every=6)
    spec = features.spec(features.RELATIVE_RAYS)
    assert got.shape == (300, 4 + 16 + 8 + 8)
    assert features.board_free(features.RELATIVE_RAYS)
    np.testing.assert_array_equal(got[:, :4], states[:, 2:])
    # The path points the relative set has (0, 2, 5, 10 cm) are the same numbers here.
    rel = Features(hard, features.RELATIVE).batch(states, waypoints)
    for k, ahead in enumerate(features.RELATIVE_AHEAD_M):
        j = spec.ahead_m.index(ahead)
        np.testing.assert_array_equal(got[:, 4 + 2 * j : 6 + 2 * j], rel[:, 4 + 2 * k : 6 + 2 * k])
    holes = got[:, 20:28].reshape(-1, 4, 2)
    for row, s in zip(holes[:30], states[:30]):
        d = np.sort(np.linalg.norm(hard.holes - s[:2].astype(float), axis=1))[:4]
        np.testing.assert_allclose(np.linalg.norm(row, axis=1), d, atol=1e-6)
    rays = got[:, 28:]
    assert rays.min() >= 0 and rays.max() <= features.RAY_MAX_M + 1e-7
    assert (rays < features.RAY_MAX_M).mean() > 0.5  # on the hard board most rays meet a wall within 10 cm
    for row, s in zip(rays[:25], states[:25]):
        want = [_free_distance_by_marching(hard, s[:2].astype(float), d) for d in features.RAY_DIRECTIONS]
        np.testing.assert_allclose(row, want, atol=2e-5)


def test_a_mirrored_board_permutes_the_rays_and_flips_the_offsets(hard_mirrored):
    hard, mirrored = hard_mirrored
    states, waypoints = _states(hard, 200, seed=17)
    flipped = states.copy()
    flipped[:, 0] *= -1
    here = Features(hard, features.RELATIVE_RAYS).batch(states, waypoints)
    there = Features(mirrored, features.RELATIVE_RAYS).batch(flipped, waypoints)
    x_parts = np.arange(4, 28, 2)
    np.testing.assert_allclose(there[:, x_parts], -here[:, x_parts], atol=2e-6)
    np.testing.assert_allclose(there[:, x_parts + 1], here[:, x_parts + 1], atol=2e-6)
    # Ray k's mirror image is the ray whose direction has the x flipped.
    d = features.RAY_DIRECTIONS
    image = [int(np.argmin(np.linalg.norm(d - [-dx, dy], axis=1))) for dx, dy in d]
    assert sorted(image) == list(range(features.RAYS)) and image != list(range(features.RAYS))
    np.testing.assert_allclose(there[:, 28:][:, image], here[:, 28:], atol=2e-6)


def test_the_dense_inputs_are_the_ray_set_without_its_rays_the_same_in_batch_and_one_state():
    hard = layouts.load("cyberrunner_hard")
    f, states, waypoints, got = _batch_and_one(hard, features.RELATIVE_DENSE, 300, seed=19, unknown_every=4)
    assert got.shape == (300, 28)
    np.testing.assert_array_equal(got, Features(hard, features.RELATIVE_RAYS).batch(states, waypoints)[:, :28])
    assert features.board_free(features.RELATIVE_DENSE)
    # The path 1 cm ahead of the ball's projection, from the geometry itself.
    g = f.geometry
    for row, s, w in list(zip(got, states, waypoints))[:20]:
        first, end = (0, len(g.path)) if w < 0 else (max(min(w - 2, len(g.path) - 1), 0), min(w + 3, len(g.path)))
        s0 = g.nearest_arc_length((float(s[0]), float(s[1])), first, end)
        np.testing.assert_allclose(row[6:8], np.asarray(g.point_at_arc_length(s0 + 0.01)) - s[:2], atol=1e-6)
