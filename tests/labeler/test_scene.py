"""What the planner sees around a state: the nearest obstacles in board order, padding, the reference."""
from __future__ import annotations

import numpy as np
import pytest

from common.geometry import BoardGeometry
from common.segments import point_box_distance
from labeler.config import NmpcConfig
from labeler.scene import BEHIND, SceneBuilder

DT = 1 / 55


@pytest.fixture(scope="module")
def brio_scenes(brio_board):
    return SceneBuilder(BoardGeometry(brio_board), n_holes=5, n_walls_h=4, n_walls_v=6)


def _nearest(distances, k):
    return np.sort(np.argsort(distances)[:k])


@pytest.mark.parametrize("point", [(-0.1, 0.08), (0.0, 0.0), (0.11, -0.09), (0.05, 0.02)])
def test_obstacles_are_the_nearest_ones_in_board_order(brio_scenes, brio_board, point):
    p = np.array(point)
    holes, walls_h, walls_v = brio_scenes.obstacles(p)
    n_h = len(brio_board.walls_h)
    boxes = brio_board.wall_boxes
    expect_holes = _nearest(np.linalg.norm(brio_board.holes - p, axis=1), 5)
    expect_h = _nearest(point_box_distance(p, boxes[:n_h])[0], 4)
    expect_v = _nearest(point_box_distance(p, boxes[n_h:])[0], 6)
    np.testing.assert_array_equal(holes, brio_board.holes[expect_holes])
    np.testing.assert_array_equal(walls_h, brio_board.walls_h[expect_h])
    np.testing.assert_array_equal(walls_v, brio_board.walls_v[expect_v])


def test_a_small_board_is_padded_with_obstacles_far_off_it(test_board):
    scenes = SceneBuilder(BoardGeometry(test_board), n_holes=5, n_walls_h=4, n_walls_v=6)
    holes, walls_h, walls_v = scenes.obstacles(np.zeros(2))
    assert holes.shape == (5, 2) and walls_h.shape == (4, 3) and walls_v.shape == (6, 3)
    np.testing.assert_array_equal(holes[:2], test_board.holes[np.sort([0, 1])])
    np.testing.assert_array_equal(walls_h[:1], test_board.walls_h)
    np.testing.assert_array_equal(walls_v[:1], test_board.walls_v)
    for pad in (holes[2:], walls_h[1:], walls_v[1:]):
        assert np.all(np.abs(pad) > 1.0)  # a metre and more off the board centre: constrains nothing


def test_reference_starts_at_the_ball_and_advances_speed_dt_per_stage(test_board):
    g = BoardGeometry(test_board)
    scenes = SceneBuilder(g, n_holes=2, n_walls_h=1, n_walls_v=1)
    # A ball 5 mm off the middle of segment 1 (waypoints 1 -> 2 run along y = -0.04).
    ball = np.array([0.0, -0.035])
    ref, target = scenes.reference(ball, 1, lookahead=3, speed=0.3, dt=DT, stages=100)
    assert ref.shape == (101, 2) and target == 4
    np.testing.assert_allclose(ref[0], [0.0, -0.04], atol=1e-12)  # the ball's foot point on the path
    arcs = g.cumulative[1] + 0.04 + 0.3 * DT * np.arange(101)
    np.testing.assert_allclose(ref, g.point_at(np.minimum(arcs, g.cumulative[4])), atol=1e-12)
    np.testing.assert_allclose(ref[-1], test_board.waypoints[4], atol=1e-12)  # stops at the target


def test_reference_projects_on_earlier_segments_when_the_tracked_waypoint_runs_ahead(test_board):
    g = BoardGeometry(test_board)
    scenes = SceneBuilder(g, n_holes=2, n_walls_h=1, n_walls_v=1)
    ball = np.array([-0.07, -0.04])  # on segment 0, while a noisy tracker claims waypoint BEHIND already
    ref, target = scenes.reference(ball, BEHIND, lookahead=1, speed=0.06, dt=DT, stages=10)
    np.testing.assert_allclose(ref[0], ball, atol=1e-12)  # not a reference that starts ahead of the ball
    assert target == 1
    # A ball behind even that window is projected on the first segment of it.
    ref, _ = scenes.reference(np.array([-0.1, -0.04]), BEHIND + 2, lookahead=1, speed=0.06, dt=DT, stages=10)
    np.testing.assert_allclose(ref[0], test_board.waypoints[2], atol=1e-12)


def test_reference_near_the_goal_holds_the_last_waypoint(test_board):
    scenes = SceneBuilder(BoardGeometry(test_board), n_holes=2, n_walls_h=1, n_walls_v=1)
    last = len(test_board.waypoints) - 1
    past_the_goal = test_board.waypoints[-1] + [-0.003, 0.0]
    ref, target = scenes.reference(past_the_goal, last, lookahead=3, speed=0.06, dt=DT, stages=20)
    assert target == last
    np.testing.assert_allclose(ref, np.repeat(test_board.waypoints[-1:], 21, axis=0), atol=1e-12)


def test_scene_bundles_obstacles_and_reference(brio_scenes, brio_board):
    p = (brio_board.waypoints[10] + brio_board.waypoints[11]) / 2
    scene = brio_scenes.scene(p, 10, lookahead=3, speed=0.06, dt=DT, stages=50)
    holes, _, _ = brio_scenes.obstacles(p)
    ref, target = brio_scenes.reference(p, 10, 3, 0.06, DT, 50)
    np.testing.assert_array_equal(scene.holes, holes)
    np.testing.assert_array_equal(scene.reference, ref)
    assert scene.target_waypoint == target == 13


def test_a_slowed_reference_halves_its_pace_at_a_right_angle_and_keeps_it_on_the_straight(test_board):
    """Waypoint 3 of the test board, (0.1, -0.02), turns the path from (0.05, -0.02) to (0, 0.06): 68 deg, and
    waypoint 4 by 90 + 9.5 deg (a right angle or more: the full slowing)."""
    g = BoardGeometry(test_board)
    plain = SceneBuilder(g, n_holes=2, n_walls_h=1, n_walls_v=1)
    slowed = SceneBuilder(g, n_holes=2, n_walls_h=1, n_walls_v=1, corner_speed=0.5, corner_ramp_m=0.02)
    speed, step = 0.06, 0.06 * DT

    def pace(builder, arc):
        ref, _ = builder.reference(g.point_at(np.array([arc]))[0], 0, lookahead=7, speed=speed, dt=DT, stages=1)
        return np.diff(_arcs(g, ref))[0] / step

    straight = g.cumulative[1] - 0.03  # 3 cm before waypoint 1, which does not turn
    assert pace(slowed, straight) == pytest.approx(1.0, abs=1e-6) == pace(plain, straight)
    assert pace(slowed, g.cumulative[4] - step / 2) == pytest.approx(0.5, abs=0.01)  # at the right angle
    assert pace(slowed, g.cumulative[4] - 0.01) == pytest.approx(0.75, abs=0.02)  # half way up the ramp
    turn = np.degrees(np.arccos(np.dot(*[d / np.linalg.norm(d) for d in g.direction[2:4]])))
    assert pace(slowed, g.cumulative[3] - step / 2) == pytest.approx(1 - 0.5 * turn / 90, abs=0.01)
    assert pace(slowed, g.cumulative[4] - 0.03) == pytest.approx(1.0, abs=1e-6)  # before the ramp
    assert pace(slowed, g.cumulative[4] + 0.01) == pytest.approx(0.75, abs=0.02)  # the same ramp after it
    at_once = SceneBuilder(g, n_holes=2, n_walls_h=1, n_walls_v=1, corner_speed=0.5, corner_ramp_m=0.02, corner_ramp_after_m=0.0)
    assert pace(at_once, g.cumulative[4] - 0.01) == pytest.approx(0.75, abs=0.02)
    assert pace(at_once, g.cumulative[4] + 0.002) == pytest.approx(1.0, abs=1e-6)  # full speed past the corner


def test_a_slowed_reference_still_stops_at_its_target_and_starts_at_the_ball(test_board):
    g = BoardGeometry(test_board)
    slowed = SceneBuilder(g, n_holes=2, n_walls_h=1, n_walls_v=1, corner_speed=0.3)
    ball = np.array([0.0, -0.035])
    ref, target = slowed.reference(ball, 1, lookahead=3, speed=0.3, dt=DT, stages=200)
    np.testing.assert_allclose(ref[0], [0.0, -0.04], atol=1e-9)
    np.testing.assert_allclose(ref[-1], test_board.waypoints[target], atol=1e-12)
    plain, _ = SceneBuilder(g, n_holes=2, n_walls_h=1, n_walls_v=1).reference(ball, 1, lookahead=3, speed=0.3, dt=DT, stages=200)
    arcs = _arcs(g, ref)
    assert np.all(np.diff(arcs) >= -1e-12) and np.all(arcs <= _arcs(g, plain) + 1e-9)  # never ahead of the plain one
    assert np.any(arcs < _arcs(g, plain) - 1e-3)


def _arcs(g, points):
    """Arc lengths of points on the path (each at its nearest segment)."""
    return np.array([g.nearest_arc_length(p) for p in points])


@pytest.mark.parametrize("speed, ramp, after", [(0.0, 0.02, None), (1.5, 0.02, None), (0.5, 0.0, None), (0.5, 0.02, -0.01)])
def test_a_bad_corner_slowing_is_refused(test_board, speed, ramp, after):
    with pytest.raises(ValueError, match="corner_speed"):
        NmpcConfig(corner_speed=speed, corner_ramp_m=ramp, corner_ramp_after_m=after)
    with pytest.raises(ValueError, match="corner_speed"):
        SceneBuilder(BoardGeometry(test_board), n_holes=2, n_walls_h=1, n_walls_v=1, corner_speed=speed, corner_ramp_m=ramp,
                     corner_ramp_after_m=after)
