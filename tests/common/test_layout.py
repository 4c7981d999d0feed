import copy
import json

import numpy as np
import pytest

from common import layout, segments
from common.layout import LayoutError


def _raw(name="test"):
    return json.loads(layout.resolve(name).read_text())


def _write(tmp_path, raw, text=None):
    path = tmp_path / "board.json"
    path.write_text(text if text is not None else json.dumps(raw))
    return path


@pytest.mark.parametrize(
    "mutate, expected",
    [
        (lambda r: r["holes"].append([0.2, 0.0]), r"hole 2 lies outside the board \(x=0.2000"),
        (lambda r: r["walls_h"].append([0.0, 0.2, 0.05]), r"walls_h\[1\] lies outside the board"),
        (lambda r: r["walls_v"].append([-0.2, 0.0, 0.05]), r"walls_v\[1\] lies outside the board \(y=-0.2000"),
        (lambda r: r["walls_h"].append([0.05, 0.01, 0.05]), r"walls_h\[1\] has x_end 0.01 <= x_start 0.05"),
        (lambda r: r["waypoints"].insert(1, [-0.05, 0.0]), r"waypoint 1 \(-0.0500, 0.0000\) lies inside wall walls_h\[0\] \(walls are 0.0050 m thick\); move it off the wall"),
        (lambda r: r["waypoints"].insert(1, [-0.06, -0.095]), r"waypoint 1 .* lies inside hole 1 .*move it out of the hole"),
        (lambda r: r["waypoints"].insert(1, [-0.04, 0.03]), r"path segment 0->1 crosses wall walls_h\[0\]; add a waypoint"),
        (lambda r: r.update(holes="none"), r"holes must be a JSON array, got str"),
        (lambda r: r["holes"].__setitem__(0, [0.0, "x"]), r"holes\[0\] must be a list of 2 finite numbers"),
        (lambda r: r["holes"].__setitem__(0, [0.0]), r"holes\[0\] must be a list of 2 finite numbers"),
        (lambda r: r.pop("waypoints"), r'waypoints is missing; add the key "waypoints"'),
        (lambda r: r["board"].pop("width"), r'board.width is missing'),
        (lambda r: r.update(ball_radius=-0.006), r"ball_radius must be a positive number of metres"),
        (lambda r: r.update(waypoints=[[0.0, 0.0]]), r"waypoints needs at least 2 entries"),
    ],
)
def test_broken_layout_is_refused_with_its_message(tmp_path, mutate, expected):
    raw = copy.deepcopy(_raw())
    mutate(raw)
    path = _write(tmp_path, raw)
    with pytest.raises(LayoutError, match=expected) as info:
        layout.load(path)
    assert str(path) in str(info.value)


def test_invalid_json_names_line(tmp_path):
    path = _write(tmp_path, None, text='{"name": "x",\n "board": }')
    with pytest.raises(LayoutError, match=r"invalid JSON at line 2"):
        layout.load(path)


def test_unknown_board_lists_builtins():
    with pytest.raises(LayoutError, match=r"no such file and no built-in board.*'brio'"):
        layout.load("no-such-board")


def test_brio_meets_the_full_board_figures(brio_board):
    b = brio_board
    assert (b.width, b.height) == (0.276, 0.231)
    assert len(b.holes) >= 35
    assert len(b.walls_h) + len(b.walls_v) >= 50
    assert len(b.waypoints) >= 60
    assert b.path_length >= 1.8
    # The loader already refuses a crossing; check it independently here too.
    wp = b.waypoints
    t = np.linspace(0, 1, 200)[:, None, None]
    samples = (wp[:-1] + t * (wp[1:] - wp[:-1])).reshape(-1, 2)
    assert segments.point_box_distance(samples, b.wall_boxes).min() > 0


def test_builtin_boards_are_listed():
    assert set(layout.builtin_boards()) == {"brio", "test", "cyberrunner_easy", "cyberrunner_medium", "cyberrunner_hard"}


@pytest.mark.parametrize("name, holes, waypoints", [("cyberrunner_easy", 8, 37), ("cyberrunner_medium", 16, 30), ("cyberrunner_hard", 40, 71)])
def test_the_measured_boards_are_built_in_and_credit_cyberrunner(name, holes, waypoints):
    board = layout.load(name)
    assert len(board.holes) == holes
    assert len(board.waypoints) == waypoints
    assert "CyberRunner (Bi and D'Andrea, ETH Zurich)" in board.source


def test_a_built_in_board_loads_by_the_name_it_carries_inside():
    """Model files, eval reports and recordings carry the layout's own name (``cyberrunner-hard``): loading by it
    finds the built-in board (``labyrinth moe --from-eval`` on a cyberrunner report failed without this)."""
    for board in layout.builtin_boards():
        lay = layout.load(board)
        assert layout.load(lay.name).name == lay.name
    assert layout.load("cyberrunner-hard").waypoints.shape == layout.load("cyberrunner_hard").waypoints.shape


def test_hard_reference_board_figures():
    board = layout.load("cyberrunner_hard")
    assert (len(board.walls_h), len(board.walls_v)) == (18, 35)
    assert board.path_length == pytest.approx(1.95, abs=0.01)
