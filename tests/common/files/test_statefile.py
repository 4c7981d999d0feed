"""States files: written whole, read in chunks, refused with the reason when broken."""
from __future__ import annotations

import numpy as np
import pytest

from common import layout
from common.files import statefile
from common.files.statefile import StateFileError


def _write(path, board, n=50):
    rng = np.random.default_rng(0)
    states = rng.normal(0, 0.01, (n, 6)).astype(np.float32)
    waypoints = np.minimum(np.arange(n) // 10, len(board.waypoints) - 1).astype(np.int32)
    statefile.write(path, board, states, waypoints, np.arange(n, dtype=np.int32) // 5, {"method": {"copies": 5}})
    return states, waypoints


def test_states_come_back_in_chunks_with_their_ids(tmp_path, test_board):
    states, waypoints = _write(tmp_path / "s.states", test_board)
    f = statefile.open_states(tmp_path / "s.states")
    assert f.count == 50 and f.layout.name == "test" and f.meta == {"method": {"copies": 5}}
    ids, chunk, wps = f.chunk(20, 30)
    np.testing.assert_array_equal(ids, np.arange(20, 30))
    np.testing.assert_array_equal(chunk, states[20:30])
    np.testing.assert_array_equal(wps, waypoints[20:30])
    taken, _ = f.take(np.array([3, 41]))
    np.testing.assert_array_equal(taken, states[[3, 41]])
    assert f.chunk(45, 60)[0].tolist() == list(range(45, 50))


def test_a_truncated_file_is_refused_with_the_fix(tmp_path, test_board):
    path = tmp_path / "s.states"
    _write(path, test_board)
    path.write_bytes(path.read_bytes()[:-7])
    with pytest.raises(StateFileError, match=r"\(the file is truncated\); write it again with `labyrinth augment`"):
        statefile.open_states(path)


def test_damaged_records_are_refused(tmp_path, test_board):
    path = tmp_path / "s.states"
    _write(path, test_board)
    data = bytearray(path.read_bytes())
    data[-30] ^= 0xFF  # inside the last state
    path.write_bytes(bytes(data))
    with pytest.raises(StateFileError, match="damaged"):
        statefile.open_states(path)
    statefile.open_states(path, verify=False)  # the caller may skip the check


@pytest.mark.parametrize("content, hint", [(b"", "bad magic"), (b"{\"not\": \"states\"}", "bad magic"),
                                           (statefile.MAGIC + b"\x05\x00", "truncated inside its header")])
def test_other_files_are_refused(tmp_path, content, hint):
    path = tmp_path / "x.states"
    path.write_bytes(content)
    with pytest.raises(StateFileError, match=hint):
        statefile.open_states(path)


def test_a_missing_file_says_how_to_make_one(tmp_path):
    with pytest.raises(StateFileError, match="labyrinth augment --run RUN"):
        statefile.open_states(tmp_path / "none.states")


def test_a_waypoint_the_board_lacks_is_refused(tmp_path, test_board):
    path = tmp_path / "s.states"
    statefile.write(path, test_board, np.zeros((2, 6), np.float32), np.array([0, 99], np.int32), np.zeros(2, np.int32))
    with pytest.raises(StateFileError, match="state 1 names waypoint 99"):
        statefile.open_states(path)


def test_the_board_is_checked(tmp_path, test_board):
    path = tmp_path / "s.states"
    _write(path, test_board)
    f = statefile.open_states(path)
    f.check_board(layout.load("test"))
    with pytest.raises(StateFileError, match="made for board 'test'.*pass --layout test"):
        f.check_board(layout.load("brio"))
