"""Smoke tests of the network commands with a tiny budget: collect -> train -> sim, and the benches."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from deploy.cli import main

ROOT = Path(__file__).resolve().parents[2]


def test_collect_train_sim(tmp_path, capsys):
    data, model = tmp_path / "data", tmp_path / "m.safetensors"
    assert main(["collect", "--layout", "test", "--episodes", "1", "--timeout", "5", "--out", str(data)]) == 0
    assert json.loads(capsys.readouterr().out)["samples"] > 100
    assert main(["train", "--data", str(data), "--out", str(model), "--epochs", "1", "--seed", "1"]) == 0
    trained = json.loads(capsys.readouterr().out)
    assert trained["board"] == "test" and model.exists() and (tmp_path / "m.csv").exists()
    assert main(["sim", "--layout", "test", "--controller", "nn", "--model", str(model), "--inference", "numpy",
                 "--episodes", "1", "--timeout", "2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["summary"]["inference"] == "numpy"
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "m2.safetensors"), "--epochs", "1",
                 "--init", str(model)]) == 0
    assert json.loads(capsys.readouterr().out)["policy_version"] == 1


def test_train_reports_what_training_refuses_but_lets_bugs_surface(tmp_path, capsys, monkeypatch):
    from common.files.dataset import Samples, ShardWriter

    data = tmp_path / "data"
    with ShardWriter(data, meta={"board": "test"}) as w:
        w.append(Samples.build(np.zeros((8, 6)), np.full((8, 2), np.nan), episode=0, step=np.arange(8),
                               source="offline", solver="none"))
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "m.safetensors"), "--epochs", "1"]) == 2
    assert "labyrinth train: error: train: the dataset holds no labelled samples" in capsys.readouterr().err
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "m.safetensors"), "--epochs", "0"]) == 2
    assert "train: epochs must be positive, got 0" in capsys.readouterr().err

    import learner.train

    def broken(*args, **kwargs):
        raise ValueError("a bug in the training code")

    monkeypatch.setattr(learner.train, "fit", broken)
    with pytest.raises(ValueError, match="a bug in the training code"):  # not dressed up as a usage error
        main(["train", "--data", str(data), "--out", str(tmp_path / "m.safetensors"), "--board", "test"])


def test_wrong_model_is_a_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x00" * 20)
    assert main(["sim", "--layout", "test", "--controller", "nn", "--model", str(bad)]) == 2
    assert "not a labyrinth-policy file" in capsys.readouterr().err
    assert main(["sim", "--layout", "test", "--controller", "nn"]) == 2
    assert "needs --model" in capsys.readouterr().err


def _bench(*args: str) -> dict:
    """Benches pin their process to one core, so they run in a child process."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-m", "deploy.cli", "bench", *args], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300, check=True).stdout
    return json.loads(out)


@pytest.mark.slow  # the second lane: a bench in a child process that loads torch (3 to 5 s); the paths' agreement is test_policy's
def test_bench_policy_times_every_path_with_max_and_catch_up_cost():
    result = _bench("policy", "--controls", "60", "--repeats", "1")
    assert result["states"] == 60 and result["states_from"] == "baseline run on test"
    for key in ("numpy_us", "torch_us"):
        assert set(result[key]) == {"median", "p99", "max"}
        assert 0 < result[key]["median"] <= result[key]["p99"] <= result[key]["max"]
    # The untrained default network sees the path inputs of a board with two holes, whose small spreads make its
    # folded first layer large: the paths agree to float32 rounding at that scale (the 1e-5 contract on trained
    # and well-scaled networks is tests/actors/test_policy.py's).
    assert all(p["max_abs_err"] < 1e-4 for p in result["paths"].values())
    assert result["features"] == "path"
    assert result["best"] == min(result["paths"], key=lambda n: result["paths"][n]["cost"])  # the actor's criterion
    step = result["control_step_us"]
    assert 0 < step["median"] <= step["p99"] <= step["max"]
    catch_up = result["incremental_catch_up"]
    # The map starts empty, so the first calls answer densely; how many more depends on the network (this untrained
    # one flips many units a step).
    assert 0 < catch_up["fraction"] <= 1
    assert catch_up["max_flips"] >= 8
    # What a catching-up call costs against the incremental call is the bench's figure to print, not this test's to
    # require: on a shared core a median of a few calls is as noisy as the load.
    assert catch_up["median"] > 0 and result["paths"]["numpy-incremental"]["median"] > 0


@pytest.mark.slow  # the second lane: a bench in a child process that loads torch (3 to 5 s)
def test_bench_policy_takes_the_states_of_a_recorded_run(tmp_path, capsys):
    rec = tmp_path / "run.json"
    assert main(["sim", "--layout", "test", "--episodes", "1", "--timeout", "1", "--record", str(rec)]) == 0
    capsys.readouterr()
    result = _bench("policy", "--states", str(rec), "--repeats", "1")
    assert result["states"] == 55 and result["states_from"] == str(rec)  # 1 s at 55 Hz


@pytest.mark.slow  # the second lane: a bench in a child process that loads torch (3 to 5 s)
def test_bench_train_prints_its_figures():
    result = _bench("train", "--samples", "1024", "--rounds", "1")
    assert {"samples_per_s", "epoch_samples_per_s", "ceiling_samples_per_s", "loop_over_ceiling", "naive_samples_per_s",
            "speedup", "device", "projected_s_300_epochs_960700"} <= set(result)
    assert result["samples"] == 1024 and result["validation_samples"] == 54  # the 5 % share train holds out
    assert all(result[k] > 0 for k in ("samples_per_s", "epoch_samples_per_s", "ceiling_samples_per_s", "naive_samples_per_s"))


def test_train_on_one_region_and_on_several_datasets(capsys, tmp_path):
    from common.files import dataset
    from deploy.cli import main

    rng = np.random.default_rng(0)
    for name, waypoints in (("a", np.arange(40) % 8), ("b", np.full(40, 3))):
        with dataset.ShardWriter(tmp_path / name, meta={"board": "test"}) as w:
            w.append(dataset.Samples.build(rng.normal(size=(40, 6)), rng.normal(size=(40, 2)), episode=1,
                                           step=np.arange(40), source="offline", solver="nmpc", waypoint=waypoints))
    out = tmp_path / "m.safetensors"
    small = ["--epochs", "1", "--hidden-units", "8", "--out", str(out)]
    assert main(["train", "--data", str(tmp_path / "a"), "--data", str(tmp_path / "b"), *small]) == 0
    assert json.loads(capsys.readouterr().out)["samples"] == 80
    assert main(["train", "--data", str(tmp_path / "a"), str(tmp_path / "b"), "--region", "2:4", *small]) == 0
    assert json.loads(capsys.readouterr().out)["samples"] == 10 + 40  # waypoints 2 and 3 of a, all of b
    assert main(["train", "--data", str(tmp_path / "a"), "--region", "9:12", *small]) == 2
    assert "no state of the data lies on waypoints 9 to 12" in capsys.readouterr().err


def test_train_threads_sets_torch_s_cpu_threads(capsys, tmp_path):
    import torch

    from common.files import dataset
    from deploy.cli import main

    rng = np.random.default_rng(1)
    with dataset.ShardWriter(tmp_path / "d", meta={"board": "test"}) as w:
        w.append(dataset.Samples.build(rng.normal(size=(20, 6)), rng.normal(size=(20, 2)), episode=1,
                                       step=np.arange(20), source="offline", solver="nmpc"))
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        args = ["train", "--data", str(tmp_path / "d"), "--epochs", "1", "--hidden-units", "8",
                "--out", str(tmp_path / "m.safetensors")]
        assert main([*args, "--threads", "1"]) == 0 and torch.get_num_threads() == 1
        with pytest.raises(SystemExit):
            main([*args, "--threads", "0"])
    finally:
        torch.set_num_threads(before)


TEACHERS = {"brio": "mpc@0123456789", "cyberrunner_easy": "mpc-privileged@0123456789"}
"""The teacher of each board's rows in :func:`_board_shards` (two teachers, so that a count cannot be right by chance)."""


def _board_shards(root, boards, rng):
    """A small labelled dataset per board, its states on that board's path."""
    from common import layout as layouts
    from common.files import dataset

    for board in boards:
        lay = layouts.load(board)
        at = rng.integers(0, len(lay.waypoints), 60)
        states = np.concatenate([lay.waypoints[at] + rng.normal(0, 0.005, (60, 2)), rng.normal(0, 0.05, (60, 4))], 1)
        with dataset.ShardWriter(root / board, meta={"board": board}) as w:
            w.append(dataset.Samples.build(states, rng.normal(size=(60, 2)), episode=1, step=np.arange(60),
                                           source="offline", solver="nmpc", waypoint=at, teacher=TEACHERS[board]))


def test_train_on_several_boards_needs_the_board_free_inputs_and_records_the_boards(capsys, tmp_path):
    from common.files import modelfile

    _board_shards(tmp_path, ("brio", "cyberrunner_easy"), np.random.default_rng(1))
    data = ["--data", str(tmp_path / "brio"), "--data", str(tmp_path / "cyberrunner_easy")]
    small = ["--epochs", "1", "--hidden-units", "8"]
    joint = tmp_path / "joint.safetensors"
    assert main(["train", *data, *small, "--features", "relative", "--out", str(joint)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["boards"] == ["brio", "cyberrunner_easy"] and printed["samples"] == 120
    assert printed["teachers"] == {"mpc@0123456789": 60, "mpc-privileged@0123456789": 60}  # the rows it learnt from
    meta = modelfile.load(joint).meta
    assert meta.training["teachers"] == printed["teachers"]
    assert meta.boards == ("brio", "cyberrunner_easy") and meta.board == "brio+cyberrunner_easy"
    assert meta.training["samples_per_board"] == {"brio": 60, "cyberrunner_easy": 60}
    assert main(["train", *data, *small, "--features", "path", "--out", str(tmp_path / "p.safetensors")]) == 2
    err = capsys.readouterr().err
    assert "the 'path' input set holds each board's absolute coordinates" in err and "--features relative" in err
    assert main(["train", *data, *small, "--features", "relative", "--board", "brio", "--out", str(joint)]) == 2
    assert "leave --board out" in capsys.readouterr().err


def test_each_board_s_samples_get_their_own_board_s_inputs():
    from common import features, layout as layouts
    from common.features import Features
    from common.files import dataset
    from learner.train import BoardSamples, board_inputs

    rng = np.random.default_rng(2)
    parts = []
    for board in ("brio", "cyberrunner_medium"):
        lay = layouts.load(board)
        at = rng.integers(0, len(lay.waypoints), 30)
        states = np.concatenate([lay.waypoints[at], rng.normal(0, 0.05, (30, 4))], 1)
        parts.append(BoardSamples(board, dataset.Samples.build(states, rng.normal(size=(30, 2)), episode=1,
                                                               step=np.arange(30), source="offline", solver="nmpc",
                                                               waypoint=at), lay))
    samples, inputs, rows = board_inputs(parts, features.RELATIVE)
    want = np.concatenate([Features(p.layout, features.RELATIVE).batch(p.samples.states, p.samples.waypoint)
                           for p in parts])
    np.testing.assert_array_equal(inputs, want)
    assert rows == {"brio": 30, "cyberrunner_medium": 30} and len(samples) == 60
    wrong = Features(parts[0].layout, features.RELATIVE).batch(parts[1].samples.states, parts[1].samples.waypoint)
    assert np.abs(wrong - inputs[30:]).max() > 0.01  # the other board's geometry would give other inputs


def test_a_board_free_model_drives_another_board_and_a_board_bound_one_is_refused(capsys, tmp_path):
    _board_shards(tmp_path, ("brio",), np.random.default_rng(3))
    small = ["--data", str(tmp_path / "brio"), "--epochs", "1", "--hidden-units", "8"]
    free, bound = tmp_path / "free.safetensors", tmp_path / "bound.safetensors"
    assert main(["train", *small, "--features", "relative", "--out", str(free)]) == 0
    assert main(["train", *small, "--features", "path", "--out", str(bound)]) == 0
    capsys.readouterr()
    run = ["eval", "--layout", "test", "--runs", "1", "--timeout", "1", "--json"]
    assert main([*run, "--controllers", f"nn:{free}", "--out", str(tmp_path / "e1")]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["board"] == "test" and len(report["controllers"][f"nn:{free}"]["last_waypoints"]) == 1
    assert main([*run, "--controllers", f"nn:{bound}", "--out", str(tmp_path / "e2")]) == 2
    err = capsys.readouterr().err
    assert "trained on board 'brio', not 'test'" in err and "pass --layout brio" in err and "--features relative" in err


def test_the_controller_computes_a_board_free_model_s_inputs_with_the_board_it_drives():
    import torch

    from actors.policy import NetworkController
    from common import features, layout as layouts
    from common.features import Features
    from common.files.modelfile import Architecture, ModelMeta
    from learner.network import PolicyNet

    def net(name, board):
        n = features.dim(name)
        return PolicyNet(Architecture(inputs=n, hidden=(8,), features=name), np.zeros(n, np.float32),
                         np.ones(n, np.float32)).initialize(torch.Generator().manual_seed(0)).to_weights(
                             ModelMeta(board=board, dataset_size=0))

    hard = layouts.load("cyberrunner_hard")
    controller = NetworkController(net(features.RELATIVE, "brio"), layout=hard, inference="numpy")
    state = np.array([*hard.waypoints[3], 0.01, 0, 0, 0], np.float32)
    np.testing.assert_allclose(controller.inputs(state, 3), Features(hard, features.RELATIVE).one(state, 3), atol=1e-6)
    with pytest.raises(ValueError, match=f"cannot drive board '{hard.name}'"):
        NetworkController(net(features.PATH, "brio"), layout=hard, inference="numpy")
