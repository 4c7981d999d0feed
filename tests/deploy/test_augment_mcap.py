"""``labyrinth augment --run FILE.mcap``: the rig's recorded states make the same tube as the same run recorded by
``sim --record``."""
from __future__ import annotations

import json

import numpy as np
import pytest

from actors.ros.config import RosRigConfig
from common.ros import mcap as ros_mcap
from common.files import statefile
from common.ros.messages import encode_command, encode_state
from deploy.cli import main
from tests.offline_data import synthetic_run, write_recording

METHOD = ["--window", "10", "--across", "3", "--copies", "2", "--json"]
ROS = RosRigConfig(namespace="/rig1", sign_x=-1.0, sign_beta=-1.0, origin_x_m=0.14)
"""A rig whose frame differs from the project's, named under a namespace."""
ROS_FLAGS = ["--ros-namespace", "/rig1"]


def write_mcap(path, run: np.ndarray) -> None:
    """``run`` as the rig's estimator would have sent it, a not-seen frame every 25 and a command after each."""
    names = ROS.names
    state_topic, command_topic = ros_mcap.rig_topics(names)
    with ros_mcap.McapWriter(path, ros_mcap.rig_topics(names)) as out:
        for i, state in enumerate(run):
            if i % 25 == 3:
                out.write(state_topic, encode_state(np.full(6, np.nan), ROS.state_kind))
            out.write(state_topic, encode_state(ROS.to_rig(state), ROS.state_kind))
            out.write(command_topic, encode_command(1.0, -1.0))


@pytest.fixture
def runs(tmp_path, test_board):
    run = np.round(synthetic_run(test_board), 6)  # what a JSON recording keeps
    write_mcap(tmp_path / "run.mcap", run)
    frame = tmp_path / "frame.json"
    frame.write_text(json.dumps({"sign_x": -1.0, "sign_beta": -1.0, "origin_x_m": 0.14}))
    return write_recording(tmp_path / "run.json", test_board, run), tmp_path / "run.mcap", frame


def test_an_mcap_run_makes_the_same_tube_as_the_recording_of_it(capsys, caplog, tmp_path, runs):
    recording, mcap, frame = runs
    assert main(["augment", "--run", str(recording), "--out", str(tmp_path / "a.states"), *METHOD]) == 0
    from_json = json.loads(capsys.readouterr().out)
    assert main(["augment", "--run", str(mcap), "--layout", "test", "--out", str(tmp_path / "b.states"), *METHOD,
                 *ROS_FLAGS, "--ros-config", str(frame)]) == 0
    from_mcap = json.loads(capsys.readouterr().out)
    assert "frame right" not in caplog.text
    assert from_mcap["states"] == from_json["states"] > 0 and from_mcap["episode_seed"] is None
    a, b = statefile.open_states(tmp_path / "a.states"), statefile.open_states(tmp_path / "b.states")
    assert b.layout.name == "test"
    np.testing.assert_allclose(b.records["state"], a.records["state"], atol=1e-6)
    for field in set(a.records.dtype.names) - {"state"}:  # waypoints and path points
        np.testing.assert_array_equal(b.records[field], a.records[field])


def test_an_mcap_run_needs_its_board_and_its_frame(capsys, caplog, tmp_path, runs):
    _, mcap, frame = runs
    out = str(tmp_path / "s.states")
    assert main(["augment", "--run", str(mcap), "--out", out, *METHOD, *ROS_FLAGS]) == 2
    assert "does not name its board; pass --layout" in capsys.readouterr().err
    assert main(["augment", "--run", str(mcap), "--layout", "test", "--out", out, *METHOD]) == 2
    err = capsys.readouterr().err
    assert "no channel of topic /cyberrunner_state_estimation/estimate_subimg" in err and "--ros-namespace" in err
    assert main(["augment", "--run", str(mcap), "--layout", "test", "--out", out, *METHOD, *ROS_FLAGS]) == 0  # wrong frame
    assert "from the start of test; is the rig's frame right (--ros-origin-x-m" in caplog.text
    wrong = statefile.open_states(out)
    right = tmp_path / "right.states"
    main(["augment", "--run", str(mcap), "--layout", "test", "--out", str(right), *METHOD, *ROS_FLAGS,
          "--ros-config", str(frame)])
    by_flags = tmp_path / "flags.states"
    main(["augment", "--run", str(mcap), "--layout", "test", "--out", str(by_flags), *METHOD, *ROS_FLAGS,
          "--ros-sign-x", "-1", "--ros-sign-beta", "-1", "--ros-origin-x-m", "0.14"])
    capsys.readouterr()
    right_states = statefile.open_states(right).records["state"]
    assert not np.allclose(wrong.records["state"][:10], right_states[:10], atol=1e-3)
    np.testing.assert_array_equal(statefile.open_states(by_flags).records["state"], right_states)
