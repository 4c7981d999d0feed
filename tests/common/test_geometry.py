import numpy as np
import pytest

from common import layout, segments
from common.geometry import BoardGeometry, PathTracker


@pytest.fixture(scope="module")
def brio():
    return BoardGeometry(layout.load("brio"))


def test_nearest_holes_and_walls_match_brute_force(brio):
    rng = np.random.default_rng(0)
    b = brio.layout
    for point in rng.uniform(-0.12, 0.11, (50, 2)):
        d_holes = np.linalg.norm(b.holes - point, axis=1)
        assert list(brio.nearest_holes(point, 5)) == list(np.argsort(d_holes)[:5])
        d_h = segments.point_box_distance(point, b.wall_boxes[: brio.n_h])[0]
        assert np.allclose(np.sort(d_h[brio.nearest_walls_h(point, 4)]), np.sort(d_h)[:4])
        d_v = segments.point_box_distance(point, b.wall_boxes[brio.n_h :])[0]
        got = brio.nearest_walls_v(point, 6)
        assert np.allclose(np.sort(d_v[got]), np.sort(d_v)[:6])


def test_crosses_wall_agrees_with_sampling_the_move(brio):
    rng = np.random.default_rng(1)
    a = rng.uniform(-0.13, 0.13, (3000, 2))
    b = a + rng.normal(0, 0.02, a.shape)
    a[:50, 0] = b[:50, 0]  # axis-aligned moves
    # The oracle: 400 points along each move, each tested against the walls. Only the walls whose box overlaps the
    # move's bounding box can hold one of its points, so only those pairs are sampled (the same check, 1/30 the work).
    boxes = brio.layout.wall_boxes
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    move, wall = np.nonzero((lo[:, None, 0] <= boxes[None, :, 2]) & (hi[:, None, 0] >= boxes[None, :, 0])
                            & (lo[:, None, 1] <= boxes[None, :, 3]) & (hi[:, None, 1] >= boxes[None, :, 1]))
    t = np.linspace(0, 1, 400)[:, None, None]
    samples = a[move] + t * (b[move] - a[move])  # (400, pairs, 2)
    # A point is in a wall where segments.point_box_distance is 0: within the box's closed bounds.
    inside = np.all((samples >= boxes[wall][None, :, :2]) & (samples <= boxes[wall][None, :, 2:]), axis=2).any(axis=0)
    sampled = np.zeros(len(a), bool)
    np.logical_or.at(sampled, move, inside)
    got = brio.crosses_wall(a, b)
    assert not np.any(sampled & ~got)  # never misses a crossing
    assert (got & ~sampled).mean() < 0.005  # only grazing moves between samples


def test_walls_are_boxes_with_flat_ends():
    board = layout.load("test")
    g = BoardGeometry(board)
    x1, y = board.walls_h[0, 1], board.walls_h[0, 2]  # the wall at y = 0 ends at x = 0.06
    assert g.wall_clearance(np.array([[x1 + 0.001, y]]))[0] == pytest.approx(0.001)
    assert g.wall_clearance(np.array([[x1 - 0.01, y + 0.004]]))[0] == pytest.approx(0.004 - board.wall_half_thickness)
    assert g.crosses_wall(np.array([[x1 + 0.0005, -0.01]]), np.array([[x1 + 0.0005, 0.01]]))[0] == False  # noqa: E712
    assert g.crosses_wall(np.array([[x1 - 0.0005, -0.01]]), np.array([[x1 - 0.0005, 0.01]]))[0] == True  # noqa: E712


def _along_path(board, per_segment=8):
    wp = board.waypoints
    return np.concatenate([np.linspace(wp[i], wp[i + 1], per_segment, endpoint=False) for i in range(len(wp) - 1)] + [wp[-1:]])


def test_progress_follows_the_path_to_the_end(brio):
    tracker = PathTracker(brio)
    fractions = []
    for p in _along_path(brio.layout):
        tracker.update(p)
        fractions.append(tracker.fraction[0])
    assert np.all(np.diff(fractions) >= 0)
    assert fractions[-1] == pytest.approx(1.0)
    assert tracker.last_waypoint[0] == len(brio.layout.waypoints) - 1


def test_progress_on_a_zigzag_credits_the_leg_the_ball_is_on(brio):
    wp = brio.layout.waypoints
    tracker = PathTracker(brio)
    for i in range(len(wp) - 1):
        for t in (0.2, 0.5, 0.8):
            tracker.update(wp[i] + t * (wp[i + 1] - wp[i]))
            assert tracker.last_waypoint[0] == i


def test_progress_counts_nothing_for_a_jump_through_a_wall():
    board = layout.load("test")  # two corridors split by the wall at y = 0
    g = BoardGeometry(board)
    tracker = PathTracker(g, window=len(g.path))  # window wide enough to see the far corridor
    tracker.update(np.array([-0.09, -0.04]))
    before = tracker.arc_length[0]
    tracker.update(np.array([-0.09, 0.035]))  # straight through the wall into the last corridor
    assert tracker.arc_length[0] == before
    # Walking around the wall does make progress.
    for p in _along_path(board)[:40]:
        tracker.update(p)
    assert tracker.arc_length[0] > before


def test_progress_is_refused_for_a_path_point_behind_a_wall():
    board = layout.load("test")
    g = BoardGeometry(board)
    tracker = PathTracker(g, window=len(g.path), corridor=0.1, check_jumps=False)
    tracker.update(np.array([-0.09, -0.03]))  # near the start, the far corridor is 6 cm away behind the wall
    assert tracker.last_waypoint[0] == 0


def test_point_at_inverts_arc_length(brio):
    arcs = np.linspace(0, brio.length, 37)
    pts = brio.point_at(arcs)
    cand = np.broadcast_to(np.arange(len(brio.path)), (len(pts), len(brio.path)))
    s, d, _ = brio.project_on(pts, cand)
    assert np.allclose(d.min(axis=1), 0, atol=1e-12)
    assert np.allclose(brio.point_at(arcs), pts)


def test_the_float_projection_is_the_nearest_of_project(brio):
    g = brio
    rng = np.random.default_rng(5)
    windows = [(0, None)] + [(int(f), int(f) + 6) for f in rng.integers(0, len(g.path) - 3, 500)]
    for first, last in windows:
        point = rng.uniform(-0.14, 0.14, 2)
        s, d, _ = g.project(point, first, last)
        assert g.nearest_arc_length(point, first, last) == pytest.approx(float(s[int(np.argmin(d))]), abs=1e-12)
