"""``labyrinth bench mpc`` runs and prints the fields the issue names."""
from __future__ import annotations

import json

from deploy import cli


def test_bench_mpc_prints_its_json(capsys):
    assert cli.main(["bench", "mpc", "--layout", "test", "--states", "8", "--rollout", "4"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("nmpc_warm_ms", "nmpc_cold_ms", "lmpc_ms"):
        assert set(out[key]) == {"median", "p90"}
    assert out["states"] == 8
    assert abs(out["nmpc_fraction"] + out["fallback_fraction"] + out["failed_fraction"] - 1.0) < 1e-3
    assert out["labels_per_s_per_core"] > 0
