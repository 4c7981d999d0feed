"""``labyrinth eval`` writes the report, its JSON and the figures for every controller on the same seeds."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from actors.rig_actor import initial_policy
from common.files import modelfile
from deploy.cli import main


def test_eval_reports_every_controller_on_the_same_seeds(capsys, tmp_path, test_board):
    model = modelfile.save(tmp_path / "nn.safetensors", initial_policy("test", half_extent=test_board.half_extent,
                                                                        tilt_max=np.radians([9, 6]), seed=3))
    regions = tmp_path / "regions.json"
    regions.write_text(json.dumps({"board": "test", "regions": [{"name": "all", "waypoints": [0, 8], "model": str(model)}]}))
    moe = tmp_path / "moe.safetensors"
    assert main(["moe", "--regions", str(regions), "--out", str(moe)]) == 0
    capsys.readouterr()
    out = tmp_path / "eval"
    code = main(["eval", "--controllers", f"baseline,nn:{model},moe:{moe}", "--layout", "test", "--runs", "2",
                 "--seed", "4", "--timeout", "3", "--out", str(out), "--json"])
    assert code == 0
    data = json.loads(capsys.readouterr().out)
    assert data["seeds"] == [4, 5] and set(data["controllers"]) == {"baseline", f"nn:{model}", f"moe:{moe}"}
    for entry in data["controllers"].values():
        assert set(entry) >= {"control_ms", "avg_distance", "success_rate", "time_per_waypoint_s", "success_time_s",
                              "last_waypoints"}
        assert len(entry["last_waypoints"]) == 2
    nn, mixed = data["controllers"][f"nn:{model}"], data["controllers"][f"moe:{moe}"]
    assert nn["last_waypoints"] == mixed["last_waypoints"] and nn["avg_distance"] == mixed["avg_distance"]
    md = (out / "report.md").read_text()
    assert "| metric | baseline |" in md and "real rig: NMPC" in md
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert "trajectories.png" in pngs and "last_waypoints_baseline.png" in pngs and len(pngs) == 4


@pytest.mark.parametrize("spec, hint", [("psychic", "is not a controller"), ("nn", "is not a controller"),
                                        ("baseline,baseline", "names a controller twice")])
def test_bad_specs_are_refused(capsys, spec, hint):
    assert main(["eval", "--controllers", spec, "--layout", "test", "--runs", "1"]) == 2
    assert hint in capsys.readouterr().err


def test_spec_lists_keep_the_comma_of_an_emulated_latency():
    from deploy.commands.eval import parse_spec, split_specs

    assert split_specs("baseline,mpc,mpc@46,32,nn:m.safetensors") == ["baseline", "mpc", "mpc@46,32", "nn:m.safetensors"]
    assert split_specs("mpc@46,mpc@46,32") == ["mpc@46", "mpc@46,32"]
    spec = parse_spec("mpc@46,32", mpc_clock="cpu")
    assert spec.controller.mpc_latency_ms == (46.0, 32.0) and spec.controller.mpc_clock == "cpu"
    assert parse_spec("mpc@46").controller.mpc_latency_ms == (46.0, 0.0)


def test_an_mpc_spec_names_its_expert_file(tmp_path):
    """``mpc:FILE`` (and ``mpc@MEAN,STD:FILE``) is the MPC with that --expert-config file's settings, so that two
    experts share one table; plain ``mpc`` is the default expert."""
    from deploy.commands.eval import parse_spec, split_specs
    from labeler.config import online

    fast = tmp_path / "fast.json"
    fast.write_text('{"nmpc": {"horizon": 38, "warm_solver": "sqp"}, "retry_cold": false}')
    assert split_specs(f"mpc,mpc:{fast},mpc@46,32:{fast}") == ["mpc", f"mpc:{fast}", f"mpc@46,32:{fast}"]
    assert parse_spec("mpc").controller.mpc_expert == online()
    named = parse_spec(f"mpc:{fast}", mpc_clock="cpu").controller
    assert named.mpc_expert.nmpc.horizon == 38 and named.mpc_expert.nmpc.warm_solver == "sqp"
    assert not named.mpc_expert.retry_cold and named.mpc_clock == "cpu" and named.mpc_latency_ms == (0.0, 0.0)
    late = parse_spec(f"mpc@46,32:{fast}").controller
    assert late.mpc_latency_ms == (46.0, 32.0) and late.mpc_expert == named.mpc_expert


@pytest.mark.parametrize("content, hint", [(None, "no such file"), ("{", "JSON"), ('{"nmpc": {"horizn": 3}}', "horizn")])
def test_a_bad_expert_file_is_refused_naming_it(capsys, tmp_path, content, hint):
    path = tmp_path / "expert.json"
    if content is not None:
        path.write_text(content)
    assert main(["eval", "--controllers", f"mpc:{path}", "--layout", "test", "--runs", "1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert hint in err and str(path) in err


def test_moe_plans_its_map_from_an_eval_report(capsys, tmp_path, test_board, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for name, seed in (("a", 1), ("b", 2)):
        modelfile.save(tmp_path / f"{name}.safetensors", initial_policy("test", half_extent=test_board.half_extent,
                                                                        tilt_max=np.radians([9, 6]), seed=seed))
    goal = len(test_board.waypoints) - 1
    report = tmp_path / "report.json"  # a fails at 1, b at 5: b drives the start, a the end
    report.write_text(json.dumps({"board": "test", "controllers": {
        "nn:a.safetensors": {"last_waypoints": [1, 1, goal]}, "nn:b.safetensors": {"last_waypoints": [5, 5, 5]},
        "baseline": {"last_waypoints": [goal] * 3}}}))
    assert main(["moe", "--from-eval", str(report), "--stretches", "2", "--out", "sub/moe.safetensors"]) == 0
    out = json.loads(capsys.readouterr().out)
    planned = json.loads((tmp_path / "sub/moe.regions.json").read_text())
    assert [(r["waypoints"], Path(r["model"]).name) for r in planned["regions"]] == [
        ([0, 3], "b.safetensors"), ([3, goal + 1], "a.safetensors")]
    assert out["experts"] == 2 and (tmp_path / "sub/moe.safetensors").exists()


@pytest.mark.parametrize("content, hint", [("{}", "no \"controllers\""), ('{"controllers": {"mpc": {}}}', "no nn:MODEL"),
                                           ("[1", "not valid JSON")])
def test_moe_refuses_a_report_it_cannot_plan_from(capsys, tmp_path, content, hint):
    report = tmp_path / "report.json"
    report.write_text(content)
    assert main(["moe", "--from-eval", str(report), "--out", str(tmp_path / "m.safetensors")]) == 2
    assert hint in capsys.readouterr().err
