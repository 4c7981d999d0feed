"""tools/design_boards.py: the check boards of issue 36 (a network on boards it never saw), and the built-in
boards it regenerates."""
from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common import layout, segments
from labeler.config import NmpcConfig

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "tools" / "design_boards.py"
SEEDS = range(12)


def _designer():
    spec = importlib.util.spec_from_file_location("design_boards", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


designer = _designer()


def _run(*args: str, cwd: Path = ROOT, script: Path = SCRIPT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(script), *args], cwd=cwd, capture_output=True, text=True,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})


def _path_samples(board: layout.Layout) -> np.ndarray:
    wp = board.waypoints
    t = np.linspace(0.0, 1.0, 200)[:, None, None]
    return (wp[:-1] + t * (wp[1:] - wp[:-1])).reshape(-1, 2)


def test_a_check_board_is_the_same_for_the_same_seed():
    assert json.dumps(designer.check_board(7)) == json.dumps(designer.check_board(7))
    assert json.dumps(designer.check_board(7, "hard")) == json.dumps(designer.check_board(7, "hard"))


def test_two_seeds_give_different_courses_none_a_flipped_copy_of_another_board():
    boards = [layout.from_dict(designer.check_board(seed)) for seed in SEEDS]
    others = boards + [layout.load(name) for name in layout.builtin_boards()]

    def holes_key(holes: np.ndarray, flip: np.ndarray) -> set:
        return {tuple(np.round(h * flip, 4)) for h in holes}

    flips = [np.array(f) for f in ((1, 1), (-1, 1), (1, -1), (-1, -1))]
    for i, board in enumerate(boards):
        assert board.name == f"check-medium-{SEEDS[i]}"
        for j, other in enumerate(others):
            if j == i:
                continue
            for flip in flips:
                assert holes_key(board.holes, flip) != holes_key(other.holes, np.ones(2)), (board.name, other.name)
                assert (board.waypoints.shape != other.waypoints.shape
                        or np.abs(board.waypoints * flip - other.waypoints).max() > 0.01), (board.name, other.name)


def test_the_command_writes_a_board_that_loads_in_the_rigs_frame_with_medium_figures(tmp_path):
    out = tmp_path / "boards" / "check.json"
    done = _run("--check-board", "3", "--difficulty", "medium", "--out", str(out))
    assert done.returncode == 0, done.stderr
    board = layout.load(out)
    assert json.loads(done.stdout) == {"out": str(out), **board.summary()}
    brio = layout.load("brio")
    for field in ("width", "height", "ball_radius", "hole_radius", "wall_half_thickness"):
        assert getattr(board, field) == getattr(brio, field), field
    printed = subprocess.run([sys.executable, "-m", "deploy.cli", "layout", str(out)], cwd=ROOT, capture_output=True,
                             text=True, check=True).stdout
    assert "check-medium-3" in printed and f"holes      {len(board.holes)}" in printed


@pytest.mark.parametrize("difficulty", sorted(designer.DIFFICULTIES))
def test_a_check_boards_figures_lie_between_the_measured_medium_and_hard_boards(difficulty):
    medium, hard = layout.load("cyberrunner_medium"), layout.load("cyberrunner_hard")
    for seed in SEEDS:
        board = layout.from_dict(designer.check_board(seed, difficulty))
        assert len(medium.holes) < len(board.holes) < len(hard.holes), (seed, len(board.holes))
        assert len(medium.waypoints) < len(board.waypoints) < len(hard.waypoints), (seed, len(board.waypoints))
        assert len(board.walls_h) + len(board.walls_v) >= 20, seed


@pytest.mark.parametrize("difficulty", sorted(designer.DIFFICULTIES))
def test_the_path_keeps_clear_of_the_holes_and_walls_by_what_the_mpc_keeps(difficulty):
    """The MPC keeps the ball's centre ``hole_radius + hole_margin_m`` from a hole's and ``ball_radius`` (plus
    ``wall_margin_m``) from a wall's face: the reference path leaves more than that, so that it can be followed;
    and every hole lies near the path (within 3.5 cm), not in a corner of the board the ball never sees."""
    mpc = NmpcConfig()
    for seed in SEEDS:
        board = layout.from_dict(designer.check_board(seed, difficulty))
        samples = _path_samples(board)
        to_holes = np.linalg.norm(samples[:, None] - board.holes[None], axis=2)
        assert to_holes.min() > board.hole_radius + mpc.hole_margin_m + 0.002, seed
        assert to_holes.min(axis=0).max() < 0.035, seed
        to_walls = segments.point_box_distance(samples, board.wall_boxes)
        assert to_walls.min() > board.ball_radius + mpc.wall_margin_m + 0.001, seed
        assert np.all(np.abs(samples) <= board.centre_limit - 0.003), seed


@pytest.fixture()
def copied_script(tmp_path) -> Path:
    """The designer copied into ``tmp_path/tools`` beside an empty ``tmp_path/common/boards``, where its
    no-argument mode writes (and a broken refusal cannot overwrite the project's boards)."""
    (tmp_path / "tools").mkdir()
    (tmp_path / "common" / "boards").mkdir(parents=True)
    script = tmp_path / "tools" / "design_boards.py"
    shutil.copy(SCRIPT, script)
    return script


def test_without_arguments_the_built_in_boards_are_regenerated_as_they_are(tmp_path, copied_script):
    """The command as run, in a copy of the tools folder beside an empty boards folder."""
    done = _run(cwd=tmp_path, script=copied_script)
    assert done.returncode == 0, done.stderr
    written = sorted(p.name for p in (tmp_path / "common" / "boards").iterdir())
    assert written == ["brio.json", "test.json"]
    for name in written:
        assert (tmp_path / "common" / "boards" / name).read_text() == (ROOT / "common" / "boards" / name).read_text(), name


@pytest.mark.parametrize("args, message", [
    (["--check-board", "3"], "--check-board needs --out FILE.json"),
    (["--out", "x.json"], "--out goes with --check-board SEED"),
    (["--check-board", "3", "--difficulty", "easy", "--out", "x.json"], "invalid choice: 'easy'"),
])
def test_the_command_refuses_incomplete_flags_and_says_what_to_add(args, message, tmp_path, copied_script):
    done = _run(*args, cwd=tmp_path, script=copied_script)
    assert done.returncode == 2
    assert message in done.stderr
    assert not (tmp_path / "x.json").exists()
    assert not list((tmp_path / "common" / "boards").iterdir())
