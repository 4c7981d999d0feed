"""The fault drill on the ``test`` board: the actor, the labeller service, the learner, the router and a Ray worker
are each killed with SIGKILL in turn; every fault recovers, no batch is lost or stored twice, and the versions go
on rising past the learner's restart."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from deploy.drill import DEFAULT_FAULTS as FAULTS
from deploy.launch import recorded_pids
from tests.processes import end_processes, naming

pytestmark = pytest.mark.integration


def _drill(run_dir, run_id: str, *extra: str):
    argv = [sys.executable, "-m", "deploy.cli", "drill", "--layout", "test", "--labelers", "1", "--run-id", run_id,
            "--run-dir", str(run_dir), "--gap-s", "5", "--settle-s", "8", "--increment", "200", "--json", "--quiet",
            *extra]
    try:
        done = subprocess.run(argv, capture_output=True, text=True, timeout=600,
                              env={**os.environ, "RAY_AUTH_MODE": "disabled"})
    finally:
        end_processes(naming(run_dir), groups=tuple(recorded_pids(run_dir).values()), grace_s=(10.0, 5.0))
    assert done.stdout.strip(), f"the drill printed nothing (exit {done.returncode}):\n{done.stderr[-3000:]}"
    return done.returncode, json.loads(done.stdout.strip().splitlines()[-1]), done.stderr


def _versions(out: dict) -> list[int]:
    """The versions the run's learner published, in order (its summary's increments)."""
    return [row["version"] for row in out["increments"]]


@pytest.fixture(scope="module")
def drill(tmp_path_factory):
    return _drill(tmp_path_factory.mktemp("drill") / "run", f"drill-{os.getpid()}")


@pytest.fixture(scope="module")
def outsider_drill(tmp_path_factory):
    """Issue 32: forged weights, second daggers of the run's id, and the learner and the labeller killed."""
    return _drill(tmp_path_factory.mktemp("outsider") / "run", f"outsider-{os.getpid()}",
                  "--faults", "forged-weights,learner,twin-run,labeler")


def test_every_fault_is_injected_and_recovered(drill):
    code, out, err = drill
    rows = out["drill"]
    assert [r["fault"] for r in rows] == list(FAULTS), err[-3000:]
    assert all(r["error"] is None and r["recover_s"] is not None for r in rows), rows
    assert out["all_recovered"] and out["failure"] is None and code == 0, err[-3000:]
    restarted = {r["role"] for r in out["restarts"]}
    assert {"actor", "labeler", "learner", "router"} <= restarted


def test_nothing_is_lost_or_stored_twice(drill):
    _, out, _ = drill
    d = out["delivery"]
    assert d["batches_lost"] == 0 and d["batches_stored_twice"] == 0 and d["states_stored_twice"] == 0, d
    assert d["batches_sent"] == d["batches_stored"] > 0
    assert d["rows_in_ledger"] == d["rows_in_shards"]
    assert {"rig-0", "rig-0.1"} <= set(d["rigs"])  # the restarted actor is a rig of its own
    assert out["reconciled"]


def test_versions_keep_rising_past_the_learners_restart(drill):
    _, out, _ = drill
    versions = _versions(out)
    assert versions == sorted(versions) and len(set(versions)) == len(versions), versions
    learner = next(r for r in out["drill"] if r["fault"] == "learner")
    assert versions[-1] > learner["version_before"] >= 1  # the restarted learner published more, numbered on


def test_every_role_s_memory_is_sampled(drill):
    _, out, _ = drill
    assert out["rss_mb"] and {"learner", "labeler", "actor", "router"} <= set(out["rss_mb"][0])


def test_the_drill_ends_as_a_dagger_does(drill):
    """One ending (deploy/run_end.py): the final model copied, and summary.json what --json printed."""
    _, out, _ = drill
    run_dir = Path(out["run_dir"])
    assert json.loads((run_dir / "summary.json").read_text()) == out
    assert out["final_model"] == str(run_dir / "final.safetensors") and (run_dir / "final.safetensors").exists()
    assert out["comparison"] is None  # a drill asks for no final comparison


def test_an_outsider_neither_steers_the_run_nor_shows_in_its_counts(outsider_drill):
    code, out, err = outsider_drill
    rows = {r["fault"]: r for r in out["drill"]}
    assert set(rows) == {"forged-weights", "learner", "twin-run", "labeler"}, err[-3000:]
    assert all(r["error"] is None and r["recover_s"] is not None for r in rows.values()), out["drill"]
    assert out["all_recovered"] and code == 0, err[-3000:]
    forged = rows["forged-weights"]
    sent = sum(forged["before"]["forged"].values())
    assert sent >= 5 and forged["after"]["refused"] - forged["before"]["refused"] >= sent
    assert _versions(out) == list(range(1, len(_versions(out)) + 1))  # its own learner's versions only, each once
    twins = rows["twin-run"]["after"]["twins"]
    assert {name: t["exit"] for name, t in twins.items()} == {"connect": 2, "same-dir": 2, "listen": 2}
    assert "is already live" in twins["connect"]["said"] and "is held by another labyrinth dagger" in twins["same-dir"]["said"]


def test_after_the_learner_and_the_labeller_were_killed_the_counts_equal_the_ledger_and_the_shards(outsider_drill):
    _, out, _ = outsider_drill
    c, d = out["counts"], out["delivery"]
    assert {r["role"] for r in out["restarts"]} == {"learner", "labeler"}
    assert out["reconciled"], out.get("disagree")
    assert c["stored"] == d["rows_in_shards"] == d["rows_in_ledger"] == c["labelled"] + c["failed"] > 0
    assert c["states_sent"] == c["labelled"] + c["failed"] + c["dropped"] + c["undelivered"]
    assert c["gaps"] == 0 and d["batches_lost"] == 0 and d["states_stored_twice"] == 0, (c, d)
