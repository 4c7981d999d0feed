"""The real ``labyrinth`` command, run in-process with small budgets."""
import json

import pytest

from deploy.cli import main


def run(capsys, *argv):
    """Exit code, stdout and stderr of one command (argparse's refusals exit with code 2)."""
    try:
        code = main(list(argv))
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def test_layout_json(capsys):
    code, out, _ = run(capsys, "layout", "brio", "--json")
    info = json.loads(out)
    assert code == 0
    assert info["holes"] >= 35 and info["walls"] >= 50 and info["waypoints"] >= 60
    assert info["path_length_m"] >= 1.8


def test_layout_list_names_every_built_in_board_and_its_source(capsys):
    code, out, _ = run(capsys, "layout", "--list")
    assert code == 0
    lines = {line.split()[0]: line for line in out.splitlines()}
    assert set(lines) == {"brio", "test", "cyberrunner_easy", "cyberrunner_medium", "cyberrunner_hard"}
    assert "CyberRunner (Bi and D'Andrea, ETH Zurich)" in lines["cyberrunner_hard"] and "71 waypoints" in lines["cyberrunner_hard"]
    code, out, _ = run(capsys, "layout", "--list", "--json")
    assert json.loads(out)["cyberrunner_easy"]["waypoints"] == 37
    code, _, err = run(capsys, "layout")
    assert code == 2 and "pass --list" in err


def test_sim_json_has_episodes_and_summary(capsys):
    code, out, _ = run(capsys, "sim", "--layout", "test", "--episodes", "2", "--seed", "3", "--json", "--preset", "nominal")
    data = json.loads(out)
    assert code == 0
    assert [e["seed"] for e in data["episodes"]] == [3, 4]
    assert set(data["episodes"][0]) == {"seed", "status", "steps", "time_s", "last_waypoint", "distance"}
    s = data["summary"]
    for key in ("runs", "success_rate", "avg_distance", "time_per_waypoint_s", "success_time_s", "control_ms"):
        assert key in s
    assert s["runs"] == 2 and s["success_rate"] == 1.0 and s["seeds"] == [3, 4]


@pytest.mark.parametrize("board", ["cyberrunner_easy", "cyberrunner_medium", "cyberrunner_hard"])
def test_sim_runs_the_measured_boards(capsys, board):
    code, out, _ = run(capsys, "sim", "--layout", board, "--episodes", "1", "--timeout", "3", "--json")
    assert code == 0
    assert json.loads(out)["summary"]["runs"] == 1


def test_record_and_show(capsys, tmp_path):
    rec = tmp_path / "rec.json"
    png = tmp_path / "board.png"
    assert run(capsys, "sim", "--layout", "test", "--episodes", "1", "--timeout", "2", "--record", str(rec))[0] == 0
    episodes = json.loads(rec.read_text())["episodes"]
    assert len(episodes[0]["trajectory"]) == episodes[0]["steps"] + 1
    assert run(capsys, "show", "--layout", "test", "--trajectories", str(rec), "--out", str(png))[0] == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_show_refuses_a_recording_of_another_board(capsys, tmp_path):
    rec = tmp_path / "rec.json"
    rec.write_text(json.dumps({"layout": "brio", "episodes": []}))
    code, _, err = run(capsys, "show", "--layout", "test", "--trajectories", str(rec), "--out", str(tmp_path / "x.png"))
    assert code == 2 and "recorded on board 'brio'" in err


def test_bench_sim_prints_its_figures(capsys):
    code, out, _ = run(capsys, "bench", "sim", "--layout", "test", "--seconds", "0.05")
    data = json.loads(out)
    assert code == 0
    assert data["single_realtime_factor"] > 0
    assert set(data["vector_ball_steps_per_s"]) == {"1", "64", "1024"}


@pytest.mark.parametrize(
    "argv, message",
    [
        (["sim", "--layout", "nowhere.json"], "no such file and no built-in board"),
        (["sim", "--controller", "psychic"], "invalid choice: 'psychic' (choose from 'baseline', 'mpc', 'nn')"),
        (["sim", "--surface", "-1"], "surface_deg must be >= 0"),
        (["sim", "--controller", "mpc", "--expert-config", "nowhere.json"], "--expert-config nowhere.json: no such file"),
        (["dagger", "--layout", "test", "--expert-config", "nowhere.json"], "--expert-config nowhere.json: no such file"),
        (["labeler", "--run-id", "r", "--expert-config", "nowhere.json"], "--expert-config nowhere.json: no such file"),
        (["layout", "nowhere.json"], "no such file"),
    ],
)
def test_bad_input_gets_a_clear_error(capsys, argv, message):
    code, _, err = run(capsys, *argv)
    assert code == 2
    assert message in err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["sim", "--episodes", "0"], "argument --episodes: 0 must be a positive integer"),
        (["sim", "--layout", "test", "--timeout", "0"], "rig: timeout_s must be a positive number of seconds, got 0.0"),
        (["sim", "--layout", "test", "--timeout", "inf"], "rig: timeout_s must be a positive number of seconds, got inf"),
        (["sim", "--layout", "test", "--timeout", "nan"], "command line.timeout_s: expected a number, got nan"),
        (["sim", "--layout", "test", "--goal-tolerance-m", "0"], "rig: goal_tolerance_m must be > 0 (metres from the last waypoint), got 0.0"),
        (["bench", "sim", "--layout", "test", "--seconds", "0"], "argument --seconds: 0 must be a finite number > 0"),
        (["collect", "--layout", "test", "--noise", "-0.5", "--out", "x"], "argument --noise: -0.5 must be a finite number >= 0"),
        (["train", "--data", "x", "--out", "m", "--lr", "-1"], "train: lr must be positive, got -1.0"),
    ],
)
def test_bad_values_are_refused_with_what_was_wrong(capsys, argv, message):
    code, _, err = run(capsys, *argv)
    assert code == 2
    assert message in err


def test_a_binary_file_as_layout_config_or_recording_is_refused(capsys, tmp_path):
    binary = tmp_path / "image.png"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe")
    code, _, err = run(capsys, "layout", str(binary))
    assert code == 2 and f"layout {binary}: not a text file (byte 0 is not UTF-8); pass a layout JSON file" in err
    code, _, err = run(capsys, "sim", "--layout", "test", "--rig-config", str(binary))
    assert code == 2 and f"config {binary}: not a text file (byte 0 is not UTF-8)" in err
    code, _, err = run(capsys, "show", "--layout", "test", "--trajectories", str(binary), "--out", str(tmp_path / "x.png"))
    assert code == 2 and f"{binary}: not a recording from `labyrinth sim --record` (byte 0 is not UTF-8 text)" in err


def test_rig_config_file_overrides_defaults(capsys, tmp_path):
    cfg = tmp_path / "rig.json"
    cfg.write_text(json.dumps({"timeout_s": 0.5, "model": {"damping": 0.3}}))
    code, out, _ = run(capsys, "sim", "--layout", "test", "--episodes", "1", "--rig-config", str(cfg), "--json")
    assert code == 0
    assert json.loads(out)["episodes"][0]["status"] == "timeout"
    cfg.write_text(json.dumps({"timeout": 0.5}))
    code, _, err = run(capsys, "sim", "--layout", "test", "--rig-config", str(cfg))
    assert code == 2 and "unknown key 'timeout'" in err


def test_every_subcommand_has_help(capsys):
    for sub in (["run"], ["sim"], ["layout"], ["show"], ["collect"], ["train"], ["bench"], ["bench", "sim"],
                ["bench", "mpc"], ["bench", "policy"], ["bench", "train"]):
        with pytest.raises(SystemExit) as info:
            main([*sub, "--help"])
        assert info.value.code == 0
        assert "usage: labyrinth" in capsys.readouterr().out
