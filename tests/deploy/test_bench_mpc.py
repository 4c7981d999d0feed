"""``labyrinth bench mpc`` labels rollouts cold then warm, and its figures add up."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from deploy import cli
from deploy.bench import mpc as bench

REFERENCE = Path(__file__).resolve().parents[2] / "deploy" / "experts" / "reference.json"


def test_bench_mpc_labels_each_rollout_cold_then_warm(capsys):
    assert cli.main(["bench", "mpc", "--layout", "test", "--states", "24", "--rollout", "6"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["states"] == 24
    assert out["blasfeo"] == "casadi"  # what the solvers ran on, read from the process's libraries
    warm, cold = out["nmpc_warm_ms"], out["nmpc_cold_ms"]
    # The first state of each rollout is labelled cold, the rest warm from the state before.
    assert cold["labels"] == out["rollouts"] >= 4
    assert warm["labels"] == out["states"] - out["rollouts"] > 0
    # Warm starts pay in iterations (a count, not a time: the machine's load cannot move it).
    assert warm["median_iterations"] < cold["median_iterations"]
    for key in ("nmpc_warm_ms", "nmpc_cold_ms", "lmpc_ms"):
        assert 0 < out[key]["median"] <= out[key]["p90"]
    # A label's thread CPU time is at most its wall time (the same calls; other processes' turns count in wall time only).
    assert 0 < out["label_cpu_ms"]["median"] <= out["label_ms"]["median"] + 0.05
    assert out["label_cpu_ms"]["median"] <= out["label_cpu_ms"]["p90"] <= out["label_cpu_ms"]["p99"]
    assert abs(out["nmpc_fraction"] + out["fallback_fraction"] + out["failed_fraction"] - 1.0) < 1e-3
    # Labels per second of labelling time: at most one per fastest label, at least one per slowest p90.
    assert 1e3 / max(cold["p90"], warm["p90"]) / 2 < out["labels_per_s_per_core"] < 1e3 / min(cold["median"], warm["median"]) * 2


def test_bench_mpc_labels_the_same_states_with_a_reference(capsys, tmp_path):
    short = tmp_path / "short.json"
    short.write_text('{"nmpc": {"horizon": 20}}')
    args = ["bench", "mpc", "--layout", "test", "--states", "12", "--rollout", "4", "--expert-config", str(short),
            "--reference", str(REFERENCE)]
    assert cli.main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["horizon"] == 20 and out["reference"]["horizon"] == 100  # each expert its own file's
    assert out["labels"]["compared"] == out["states"] == 12  # every state labelled by both
    by_nmpc = out["labels_by_nmpc"]["compared"]  # the states neither expert fell back on
    assert by_nmpc == 12 or (by_nmpc < 12 and min(out["nmpc_fraction"], out["reference"]["nmpc_fraction"]) < 1)
    assert 0 < out["labels"]["median"] <= out["labels"]["p99"] <= out["labels"]["max"]  # other plans, other labels
    for part in (out, out["reference"]):
        assert part["label_ms"]["median"] <= part["label_ms"]["p90"] <= part["label_ms"]["p99"]
        assert part["nmpc_cold_ms"]["labels"] == out["rollouts"]


def test_bench_mpc_repeats_each_label_from_the_same_memory(capsys):
    args = ["bench", "mpc", "--layout", "test", "--states", "8", "--rollout", "4", "--repeat", "3"]
    assert cli.main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["repeat"] == 3 and out["repeats_differing"] == 0  # the same labels each time: a function of the memory
    assert out["nmpc_cold_ms"]["labels"] == out["rollouts"] == 2  # rewound, not one more state of the rollout
    assert out["label_cpu_ms"]["median"] <= out["label_ms"]["median"] + 0.05


def test_bench_mpc_refuses_a_reference_on_another_blasfeo_before_building_either(tmp_path, monkeypatch, capsys):
    haswell = tmp_path / "haswell.json"
    haswell.write_text('{"nmpc": {"blasfeo": "haswell"}}')
    monkeypatch.setattr(bench, "_expert", lambda *a: pytest.fail("an expert was built"))
    code = cli.main(["bench", "mpc", "--layout", "test", "--states", "2", "--expert-config", str(haswell),
                     "--reference", str(REFERENCE)])
    assert code == 2 and "run `bench mpc` once per file" in capsys.readouterr().err
