"""The offline pipeline's commands, run in-process on a tiny set: augment, show --states, label, data info."""
from __future__ import annotations

import json

import pytest

from common.files import statefile
from deploy.cli import main
from tests.offline_data import synthetic_run, write_recording


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def recorded(tmp_path, test_board):
    return write_recording(tmp_path / "run.json", test_board, synthetic_run(test_board))


def test_augment_writes_the_tube_and_reports_its_size(capsys, tmp_path, recorded):
    code, out, _ = run(capsys, "augment", "--run", str(recorded), "--out", str(tmp_path / "s.states"), "--window", "10",
                       "--across", "3", "--copies", "2", "--correlated", "--json")
    assert code == 0
    info = json.loads(out)
    assert info["states"] == info["path_points"] * 3 * 2 and info["out"] == str(tmp_path / "s.states")
    f = statefile.open_states(tmp_path / "s.states")
    assert f.count == info["states"] and f.layout.name == "test"
    assert f.meta["method"]["correlated"] is True and f.meta["method"]["window"] == 10
    code, out, _ = run(capsys, "show", "--layout", "test", "--states", str(tmp_path / "s.states"), "--out", str(tmp_path / "tube.png"))
    assert code == 0 and (tmp_path / "tube.png").stat().st_size > 10_000


@pytest.mark.slow  # the second lane: keeps the default run near 3 minutes
def test_the_pipeline_labels_a_tiny_set_and_data_info_counts_every_state_once(capsys, tmp_path, recorded):
    states = tmp_path / "s.states"
    assert run(capsys, "augment", "--run", str(recorded), "--out", str(states), "--window", "10", "--across", "2",
               "--copies", "1", "--spacing-mm", "40")[0] == 0
    n = statefile.open_states(states).count
    code, out, err = run(capsys, "label", "--states", str(states), "--out", str(tmp_path / "labels"), "--local",
                         "--labelers", "2", "--chunk", "4", "--json")
    assert code == 0, err
    result = json.loads(out)
    assert set(result) >= {"states", "labelled", "fallback", "failed", "seconds", "labels_per_s", "resumed"}
    assert result["states"] == n and result["resumed"] == 0
    assert result["labelled"] + result["failed"] == n and result["check"]["ok"]
    code, out, _ = run(capsys, "label", "--states", str(states), "--out", str(tmp_path / "labels"), "--local", "--json")
    assert code == 0 and json.loads(out)["resumed"] == n
    code, out, _ = run(capsys, "data", "info", str(tmp_path / "labels"), "--json")
    info = json.loads(out)
    assert code == 0
    assert info["samples"] == info["unique_states"] == n and info["missing"] == 0 and info["repeated_state_ids"] == 0
    assert sum(info["solvers"].values()) == n and set(info["solvers"]) == {"nmpc", "lmpc", "none"}
    assert info["sources"] == {"offline": n, "online": 0} and info["boards"] == ["test"]


def test_a_run_that_did_not_reach_the_goal_is_refused(capsys, tmp_path, test_board):
    failed = write_recording(tmp_path / "fell.json", test_board, synthetic_run(test_board, until=0.5), status="fell")
    code, _, err = run(capsys, "augment", "--run", str(failed), "--out", str(tmp_path / "s.states"))
    assert code == 2 and "no episode reached the goal" in err


def test_a_recording_of_positions_only_is_refused(capsys, tmp_path):
    old = tmp_path / "old.json"  # a version 1 recording: trajectories, no estimates
    old.write_text(json.dumps({"layout": "test", "episodes": [
        {"seed": 0, "status": "goal", "steps": 2, "time_s": 0.1, "last_waypoint": 7, "distance": 1.0,
         "trajectory": [[0.0, 0.0], [0.001, 0.0], [0.002, 0.0]]}]}))
    code, _, err = run(capsys, "augment", "--run", str(old), "--out", str(tmp_path / "s.states"))
    assert code == 2 and "holds positions only" in err and "record the run again" in err


def test_label_refuses_a_states_file_for_another_board(capsys, tmp_path, recorded):
    states = tmp_path / "s.states"
    run(capsys, "augment", "--run", str(recorded), "--out", str(states), "--window", "10", "--copies", "1")
    code, _, err = run(capsys, "label", "--states", str(states), "--out", str(tmp_path / "l"), "--layout", "brio", "--local")
    assert code == 2 and "made for board 'test'" in err


def test_label_refuses_a_file_that_is_not_a_states_file(capsys, tmp_path, recorded):
    code, _, err = run(capsys, "label", "--states", str(recorded), "--out", str(tmp_path / "l"), "--local")
    assert code == 2 and "not a states file of `labyrinth augment`" in err


def test_data_info_refuses_a_directory_without_shards(capsys, tmp_path):
    code, _, err = run(capsys, "data", "info", str(tmp_path))
    assert code == 2 and "no *.lds shards" in err


def test_label_runs_the_expert_of_expert_config_and_records_it(capsys, tmp_path, recorded):
    from common.files import dataset

    states = tmp_path / "s.states"
    assert run(capsys, "augment", "--run", str(recorded), "--out", str(states), "--window", "10", "--across", "2",
               "--copies", "1", "--spacing-mm", "40")[0] == 0
    short = tmp_path / "short.json"
    short.write_text(json.dumps({"nmpc": {"horizon": 30, "compiled": False}}))  # compiling takes minutes on a clean machine
    code, _, err = run(capsys, "label", "--states", str(states), "--out", str(tmp_path / "labels"), "--local",
                       "--chunk", "4", "--expert-config", str(short), "--json")
    assert code == 0, err
    expert = dataset.headers([tmp_path / "labels"])[0]["meta"]["expert"]
    assert expert["nmpc"]["horizon"] == 30 and expert["warm_shift"] is False  # the offline expert, overridden
    plans = dataset.read([tmp_path / "labels"])
    assert len(plans) == statefile.open_states(states).count
    # Resuming with another expert would mix two experts' labels: refused, with the fix. (Another short one: label
    # builds its expert before it reads the directory, and the default's longer horizon takes seconds to build.)
    shorter = tmp_path / "shorter.json"
    shorter.write_text(json.dumps({"nmpc": {"horizon": 20, "compiled": False}}))
    code, _, err = run(capsys, "label", "--states", str(states), "--out", str(tmp_path / "labels"), "--local",
                       "--expert-config", str(shorter), "--json")
    assert code == 2 and "nmpc.horizon" in err and "--expert-config" in err
