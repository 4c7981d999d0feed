"""The one ending of an online run (deploy/run_end.py), on a finished run's summary built by hand: no process, no
router, no Ray. It writes summary.json field by field, copies the newest weights to final.safetensors, runs the
final comparison only when asked and only for a run that neither failed nor was interrupted, and says how the
command exits."""
from __future__ import annotations

import dataclasses
import json

import pytest

from actors.episode import EpisodeResult
from actors.sim.config import RigConfig
from deploy import report, run_end
from deploy.online_run import DaggerOptions
from deploy.run_summary import (Counts, Episodes, Evaluation, Increment, LearnerTime, PoolTime, RigTime, RunSummary,
                                WhereTimeGoes, to_json)

DELIVERY = {"batches_sent": 4, "batches_stored": 4, "batches_lost": 0, "batches_stored_twice": 0, "rows_in_ledger": 40,
            "rows_in_shards": 40, "states_stored_twice": 0, "rigs": {"rig-0": {"sent": 4, "stored": 4, "lost": 0}}}


def finished(run_dir, **changes) -> RunSummary:
    """A run of two versions, both evaluated, that reconciles, as OnlineRun.summary() would leave it."""
    o = DaggerOptions(layout="test", run_dir=run_dir, run_id="ending")
    summary = RunSummary(
        run_id="ending", run_dir=str(run_dir), end="2 increments", failure=None, interrupted=None, wall_s=61.5,
        increments=(Increment(version=1, samples=20, wall_s=20.1, train_s=3.0, loss=0.5, eval_distance=0.25,
                              eval_success=0.0),
                    Increment(version=2, samples=40, wall_s=40.2, train_s=2.5, loss=0.25, eval_distance=0.5,
                              eval_success=0.5)),
        evals={1: Evaluation(samples=20, distance=0.25, success_rate=0.0),
               2: Evaluation(samples=40, distance=0.5, success_rate=0.5)},
        actor_versions=(0, 1, 2), counts=Counts(states_sent=40, labelled=38, failed=2, stored=40),
        reconciled=True, disagree=(), weights_refused={}, rejected_by_role={"actor": 0, "dagger": 0}, resubmitted=0,
        labels_per_s=12.5, solver_labels_per_s=14.0, warm_fraction=0.9, warm_solve_ms_median=3.0,
        cold_solve_ms_median=9.0, expert_steps=30, expert_late=1, episodes=Episodes(total=3, goals=1, falls=2),
        recipe=o.recipe,
        time=WhereTimeGoes(rigs=1, per_rig={"rig-0": RigTime(states_visited=40, wait_s=6.0, batches_sent=4,
                                                             states_per_s=0.7, wait_fraction=0.1)},
                           driving_s=60.0, label_wait_s=6.0, pool=PoolTime(workers=1, busy_fraction=0.8,
                                                                           busy_fraction_after_first_increment=0.85),
                           learner=LearnerTime(train_s=(3.0, 2.5))),
        delivery=DELIVERY, restarts=(), drill=None, all_recovered=None,
        rss_mb=({"t_s": 0.0, "learner": 300.0},))
    return dataclasses.replace(summary, **changes)


def with_weights(run_dir, versions=(2, 10, 9)) -> None:
    """RUN_DIR/weights/vNNNN.safetensors as the learner names them, each holding its version's bytes."""
    (run_dir / "weights").mkdir(parents=True)
    for v in versions:
        (run_dir / "weights" / f"v{v:04d}.safetensors").write_bytes(f"weights of v{v}".encode())


def options(run_dir, final_episodes: int = 0, **changes) -> DaggerOptions:
    return DaggerOptions(layout="test", run_dir=run_dir, run_id="ending", final_episodes=final_episodes, **changes)


def no_comparison(*args, **kwargs):
    raise AssertionError("the final comparison ran")


compared: list = []
"""The controllers of each fake_compare call."""


def fake_compare(controllers, *, layout, rig, seeds, workers):
    """Episodes as report.compare returns them: the network halfway, the expert at the goal."""
    assert layout == "test" and isinstance(rig, RigConfig) and workers >= 1
    compared.append(controllers)
    score = {"network": ("fell", 0.5, 1.0), "expert": ("goal", 1.0, 30.0)}
    return {name: [EpisodeResult(seed=s, status=score[name][0], steps=100, time_s=2.0, last_waypoint=3,
                                 distance=score[name][1], control_ms=(score[name][2],)) for s in seeds]
            for name in controllers}


def test_summary_json_holds_every_field_under_the_keys_its_readers_use(tmp_path, monkeypatch):
    monkeypatch.setattr(report, "compare", no_comparison)
    ending = run_end.finish(options(tmp_path), finished(tmp_path))
    written = json.loads((tmp_path / "summary.json").read_text())
    assert written == json.loads(to_json(ending.summary))  # what --json prints
    assert list(written) == [f.name for f in dataclasses.fields(RunSummary)]
    # the keys the tests, the bench, the docs and the drill read
    assert {"run_id", "run_dir", "end", "failure", "interrupted", "wall_s", "increments", "evals", "actor_versions",
            "counts", "reconciled", "disagree", "weights_refused", "rejected_by_role", "resubmitted", "labels_per_s",
            "solver_labels_per_s", "warm_fraction", "episodes", "recipe", "time", "delivery", "restarts", "drill",
            "rss_mb", "final_model", "comparison_table", "final", "expert", "comparison"} <= set(written)
    assert list(written["counts"]) == ["states_sent", "labelled", "failed", "dropped", "undelivered", "stored",
                                       "rejected", "gaps", "expired", "labels_late", "wanted", "republished"]
    assert written["increments"][1] == {"version": 2, "samples": 40, "wall_s": 40.2, "train_s": 2.5, "loss": 0.25,
                                        "eval_distance": 0.5, "eval_success": 0.5}
    assert written["evals"] == {"1": {"samples": 20, "distance": 0.25, "success_rate": 0.0},
                                "2": {"samples": 40, "distance": 0.5, "success_rate": 0.5}}
    assert written["time"]["pool"]["busy_fraction"] == 0.8 and written["time"]["learner"]["train_s"] == [3.0, 2.5]
    assert written["time"]["per_rig"]["rig-0"]["wait_fraction"] == 0.1
    assert written["recipe"]["features"] == "path" and written["recipe"]["label_every"] == 2
    assert written["episodes"] == {"total": 3, "goals": 1, "falls": 2, "timeouts": 0}
    assert written["delivery"] == DELIVERY and written["rss_mb"] == [{"t_s": 0.0, "learner": 300.0}]
    assert (tmp_path / "dagger_curve.png").stat().st_size > 0  # two versions evaluated: the curve


@pytest.mark.parametrize("changes, code", [
    ({}, 0),
    ({"failure": "the learner process exited with status -9 after 1 restarts", "end": "the learner process failed"}, 1),
    ({"interrupted": "SIGTERM", "end": "interrupted by SIGTERM"}, 130),
    ({"interrupted": "SIGINT", "failure": "the actor process exited with status 1"}, 1),  # a failure comes first
    ({"drill": ({"fault": "actor", "recovered_at_s": 9.0},), "all_recovered": True}, 0),
    ({"drill": ({"fault": "actor", "recovered_at_s": None},), "all_recovered": False}, 1),
    ({"drill": ({"fault": "actor", "recovered_at_s": 9.0},), "all_recovered": True,
      "delivery": dict(DELIVERY, batches_lost=1)}, 1),
])
def test_the_exit_code(tmp_path, monkeypatch, changes, code):
    monkeypatch.setattr(report, "compare", no_comparison)
    ending = run_end.finish(options(tmp_path), finished(tmp_path, **changes))
    assert ending.exit_code == code
    assert json.loads((tmp_path / "summary.json").read_text())["drill"] == (
        [dict(r) for r in changes["drill"]] if "drill" in changes else None)


def test_the_final_model_is_a_copy_of_the_newest_weights(tmp_path, monkeypatch):
    monkeypatch.setattr(report, "compare", no_comparison)
    with_weights(tmp_path)
    ending = run_end.finish(options(tmp_path), finished(tmp_path))
    assert (tmp_path / "final.safetensors").read_bytes() == b"weights of v10"  # v0010, not v0009
    assert ending.summary.final_model == str(tmp_path / "final.safetensors")
    assert json.loads((tmp_path / "summary.json").read_text())["final_model"] == str(tmp_path / "final.safetensors")


def test_a_run_that_published_no_weights_has_no_final_model(tmp_path, monkeypatch):
    monkeypatch.setattr(report, "compare", no_comparison)
    ending = run_end.finish(options(tmp_path), finished(tmp_path, increments=(), evals={}))
    assert ending.summary.final_model is None and not (tmp_path / "final.safetensors").exists()
    assert not (tmp_path / "dagger_curve.png").exists()  # nothing evaluated: no curve


@pytest.mark.parametrize("changes", [{"failure": "the learner process failed"}, {"interrupted": "SIGTERM"}])
def test_a_failed_or_interrupted_run_is_not_held_up_by_the_final_comparison(tmp_path, monkeypatch, changes):
    monkeypatch.setattr(report, "compare", no_comparison)
    with_weights(tmp_path)
    ending = run_end.finish(options(tmp_path, final_episodes=2), finished(tmp_path, **changes))
    s = ending.summary
    assert (s.comparison, s.final, s.expert, s.comparison_table, ending.table) == (None, None, None, None, None)
    assert not (tmp_path / "comparison.md").exists()
    assert (tmp_path / "final.safetensors").exists()  # kept for `labyrinth eval` to compare later


def test_no_comparison_when_none_is_asked_for(tmp_path, monkeypatch):
    monkeypatch.setattr(report, "compare", no_comparison)
    with_weights(tmp_path)
    assert run_end.finish(options(tmp_path, final_episodes=0), finished(tmp_path)).summary.comparison is None


def test_the_final_comparison_goes_into_the_summary_and_comparison_md(tmp_path, monkeypatch):
    monkeypatch.setattr(report, "compare", fake_compare)
    with_weights(tmp_path)
    ending = run_end.finish(options(tmp_path, final_episodes=2), finished(tmp_path))
    written = json.loads((tmp_path / "summary.json").read_text())
    assert set(written["comparison"]) == {"network", "expert"}
    assert written["final"] == {"distance": 0.5, "success_rate": 0.0, "control_ms": 1.0}
    assert written["expert"] == {"distance": 1.0, "success_rate": 1.0, "control_ms": 30.0}
    assert written["final"]["distance"] == written["comparison"]["network"]["distance"]
    assert [e["seed"] for e in written["comparison"]["expert"]["episodes"]] == [1000000, 1000001]
    assert written["comparison_table"] == str(tmp_path / "comparison.md")
    assert ending.table is not None and (tmp_path / "comparison.md").read_text() == ending.table.markdown()


def test_the_final_comparison_drives_the_runs_own_expert(tmp_path, monkeypatch):
    """The expert of the final table is the one that labelled the run (``--expert-config``), not the defaults."""
    from labeler.config import ExpertConfig, NmpcConfig

    monkeypatch.setattr(report, "compare", fake_compare)
    with_weights(tmp_path)
    expert = ExpertConfig(nmpc=NmpcConfig(horizon=38, warm_solver="sqp"))
    compared.clear()
    run_end.finish(options(tmp_path, final_episodes=1, expert=expert), finished(tmp_path))
    (controllers,) = compared
    assert controllers["expert"].name == "mpc" and controllers["expert"].mpc_expert == expert
    assert controllers["network"].name == "nn" and controllers["network"].model == str(tmp_path / "final.safetensors")


def test_where_the_time_goes_from_the_roles_figures():
    actor = {"actor/driving_s": 50.0, "actor/label_wait_s": 5.0, "actor/rig/rig-0/states_visited": 100.0,
             "actor/rig/rig-0/wait_s": 5.0, "actor/rig/rig-0/batches_sent": 10.0, "actor/rig/rig-0/states_per_s": 2.0}
    labeller = {"labeler/active_s": 40.0, "labeler/busy_s": 60.0, "labeler/occupied_s": 76.0, "labeler/workers": 2.0}
    t = WhereTimeGoes.of(actor, labeller, workers=1, first={"labeler/active_s": 20.0, "labeler/busy_s": 20.0,
                                                            "labeler/occupied_s": 38.0}, train_s=(1.5,))
    assert t.per_rig == {"rig-0": RigTime(states_visited=100.0, wait_s=5.0, batches_sent=10.0, states_per_s=2.0,
                                          wait_fraction=0.1)}
    assert (t.rigs, t.driving_s, t.label_wait_s) == (1, 50.0, 5.0)
    assert t.pool == PoolTime(workers=2, busy_fraction=0.75, busy_fraction_after_first_increment=1.0,
                              occupied_fraction=0.95, occupied_fraction_after_first_increment=0.95)
    older = WhereTimeGoes.of(actor, {"labeler/active_s": 40.0, "labeler/busy_s": 60.0, "labeler/workers": 2.0},
                             workers=1, first={}, train_s=())
    assert older.pool.busy_fraction == 0.75 and older.pool.occupied_fraction is None  # a labeller that never said
    assert WhereTimeGoes.of({}, {}, workers=3, first={}, train_s=()).pool == PoolTime(3, None, None)
