"""Smoke tests of the network commands with a tiny budget: collect -> train -> sim, and the benches."""
import json
import os
import subprocess
import sys
from pathlib import Path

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


def test_bench_policy_prints_its_keys():
    result = _bench("policy", "--states", "60", "--repeats", "1")
    assert {"numpy_us", "torch_us", "best_us"} <= set(result)
    assert set(result["numpy_us"]) == {"median", "p99"} and set(result["torch_us"]) == {"median", "p99"}
    assert all(p["max_abs_err"] < 1e-5 for p in result["paths"].values())


def test_bench_train_prints_its_keys():
    result = _bench("train", "--samples", "1024", "--rounds", "1")
    assert {"samples_per_s", "compute_bound_samples_per_s", "naive_samples_per_s", "speedup", "device",
            "projected_s_300_epochs_960700"} <= set(result)
