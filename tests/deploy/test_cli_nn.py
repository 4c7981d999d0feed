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
