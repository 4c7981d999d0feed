"""Online DAgger with real processes on loopback: a router, and ``labyrinth run`` (the main job, which is
``labyrinth dagger``) starting the learner, the labeller service (two Ray workers), the rig actor and the
evaluator. One run serves every test of the module.

While it runs, the test injects malformed payloads on every key of the run and kills one labeller
worker. The run must go on to its increments, every rejection must be counted, the worker must be
restarted, and the totals must reconcile with every state labelled exactly once; at its end it prints
its increments and the final comparison of the network with the expert.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from common import codec, wire
from common.files import dataset
from common.wire.keys import Keys
from common.wire.messages import LabelledBatch, Metrics, StateBatch
from common.wire.seal import unverified
from common.wire.transport import TransportConfig, open_session
from deploy.launch import recorded_pids
from deploy.net import free_port
from tests.processes import end_processes, naming, running, stop_group
from tests.waiting import wait_until

RUN = f"itest-{os.getpid()}"


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "deploy.cli", *args]


def _left(run_dir) -> list[str]:
    """Processes whose command line names this run's directory (its dagger and roles), as `pgrep -af` lists them."""
    return running(naming(run_dir))


def _end_run(dagger: subprocess.Popen | None, run_dir, run_id: str) -> None:
    """End the dagger and every role it recorded in ``pids.json``, asking first: each role leads its own process
    group, and the labeller's Ray processes are in its group. Then whatever still names the run."""
    groups = ([dagger.pid] if dagger is not None else []) + list(recorded_pids(run_dir).values())
    end_processes(naming(run_dir), groups=tuple(groups), grace_s=(15.0, 10.0))
    if dagger is not None:
        try:
            dagger.wait(timeout=5)  # reap it
        except subprocess.TimeoutExpired:
            pass


def _bad_payloads(kind: str) -> list[bytes]:
    """Garbage, an unknown kind, a wrong schema version, a body that misses its fields."""
    return [
        b"\x00\xffnot msgpack at all",
        codec.encode({"kind": "telemetry", "v": 1, "body": {}}),
        codec.encode({"kind": kind, "v": 99, "body": {}}),
        codec.encode({"kind": kind, "v": 1, "body": {"seq": "seven"}}),
    ]


def _nan_states() -> bytes:
    states = np.zeros((2, 6), np.float32)
    states[1, 2] = np.nan
    return wire.encode(StateBatch(rig="rig-x", seq=0, state_ids=np.arange(2), episode=1, steps=np.arange(2, dtype=np.int32),
                                  waypoints=np.zeros(2, np.int32), states=states, policy_version=0, time=time.time(),
                                  urgent=False))


def _nan_labels() -> bytes:
    return wire.encode(LabelledBatch(
        rig="rig-0", seq=0, episode=1, worker="w9", teacher="mpc@0123456789", state_ids=np.arange(1), steps=np.zeros(1, np.int32), waypoints=np.zeros(1, np.int32),
        states=np.full((1, 6), np.nan, np.float32), commands=np.zeros((1, 2), np.float32), solvers=("nmpc",),
        statuses=("ok",), solve_ms=np.ones(1, np.float32), warm=np.zeros(1, bool), policy_version=0, sent=0.0,
        time=0.0, urgent=False))


@dataclass(frozen=True)
class Run:
    """What the module's one run left: its summary (summary.json), its folder, what the test did to it, what it printed."""

    summary: dict
    run_dir: Path
    injected: list[str]
    """The keys malformed payloads were put on."""
    killed: list[int]
    """The labeller worker killed (its pid)."""
    out: str
    """What it printed on stdout (the increments, the totals, the final comparison's table)."""


@pytest.fixture(scope="module")
def dagger_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("dagger")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = dict(os.environ, RAY_AUTH_MODE="disabled", PYTHONUNBUFFERED="1")
    learner_cfg = tmp / "learner.json"
    learner_cfg.write_text(json.dumps({"first_epochs": 10, "epochs": 4, "min_steps": 40, "train": {"batch_size": 128}}))
    router = subprocess.Popen(_cli("router", "--listen", endpoint), env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              start_new_session=True)
    dagger = None
    keys = Keys(RUN)
    seen: dict = {"labelled": 0, "pids": {}}
    injected: list[str] = []
    killed: list[int] = []
    try:
        assert b"listening" in router.stdout.readline()
        # the main job, as the README runs it, with the final comparison on one held-out seed
        dagger = subprocess.Popen(
            _cli("run", "--layout", "test", "--labelers", "2", "--increments", "3", "--increment", "300",
                 "--until-distance", "0", "--budget-s", "1500", "--eval-episodes", "1", "--final-episodes", "1",
                 "--timeout", "20", "--learner-config", str(learner_cfg), "--connect", endpoint, "--run-id", RUN,
                 "--run-dir", str(tmp / "run"), "--quiet"),
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, text=True)
        ended = lambda: dagger.poll() is not None  # noqa: E731
        deadline = time.monotonic() + 1600  # the run ends at its third increment: minutes here, more on a slow machine
        left = lambda: max(1.0, deadline - time.monotonic())  # noqa: E731
        # An outsider: a plain session (no token, no run key) that reads the sealed metrics unchecked, as
        # `labyrinth monitor` does, and puts payloads on every key of the run.
        session = open_session(TransportConfig(connect=(endpoint,)))
        decoder = wire.Decoder(Metrics)
        try:
            def on_metrics(sample) -> None:
                msg = decoder.decode(unverified(sample.payload.to_bytes()))
                if msg is not None and msg.role == "labeler":
                    seen["labelled"] = msg.values.get("labeler/labelled", 0)
                    seen["pids"] = {k: int(v) for k, v in msg.values.items() if k.endswith("/pid")}

            watcher = session.declare_subscriber(keys.all_metrics, on_metrics)
            wait_until(lambda: seen["labelled"] >= 40 or ended(), "40 states labelled", timeout_s=left(), every_s=0.2)
            if not ended():
                targets = {keys.states("rig-x"): "states", keys.labels("rig-0"): "labels", keys.weights: "weights",
                           keys.eval: "eval", keys.metrics("actor", "fake"): "metrics", keys.control: "control"}
                for key, kind in targets.items():
                    for payload in _bad_payloads(kind):
                        session.put(key, payload)
                    injected.append(key)
                session.put(keys.states("rig-x"), _nan_states())
                session.put(keys.labels("rig-0"), _nan_labels())
            wait_until(lambda: (seen["labelled"] >= 150 and seen["pids"]) or ended(), "150 states labelled",
                       timeout_s=left(), every_s=0.2)
            if not ended():
                pid = sorted(seen["pids"].items())[0][1]
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
            watcher.undeclare()
            out, err = dagger.communicate(timeout=left())
        finally:
            session.close()
        assert dagger.returncode == 0, err[-3000:]
        summary = json.loads((tmp / "run" / "summary.json").read_text())
        yield Run(summary, tmp / "run", injected, killed, out)
    finally:
        _end_run(dagger, tmp / "run", RUN)
        stop_group(router, 15.0)
    assert _left(tmp / "run") == []


@pytest.mark.integration
@pytest.mark.timeout(2400)  # the shared run's setup counts here: minutes, more on a slow machine
def test_the_run_reaches_its_increments_and_the_actor_swaps_them_in(dagger_run):
    summary = dagger_run.summary
    increments = summary["increments"]
    assert len(increments) >= 3, summary["end"]
    assert [r["version"] for r in increments] == list(range(1, len(increments) + 1))
    assert all(r["samples"] >= 300 * (i + 1) for i, r in enumerate(increments))
    versions = summary["actor_versions"]
    assert versions[0] == 0 and versions == sorted(set(versions)) and len(versions) >= 2
    recipe = summary["recipe"]  # the settings the roles ran with, the learner config file's included
    assert recipe["features"] == "path" and recipe["increment"] == 300 and recipe["label_every"] == 2
    assert recipe["epochs"] == 4 and recipe["first_epochs"] == 10 and recipe["batch_size"] == 128
    assert recipe["label"] == "tracker along the plan of 2 steps before" and recipe["beta"] == 1.0


@pytest.mark.integration
@pytest.mark.timeout(2400)  # the shared run's setup counts here: minutes, more on a slow machine
def test_totals_reconcile_and_every_state_is_labelled_exactly_once(dagger_run):
    summary, run_dir = dagger_run.summary, dagger_run.run_dir
    c = summary["counts"]
    assert summary["reconciled"], c
    assert c["dropped"] == 0 and c["gaps"] == 0
    assert c["states_sent"] == c["labelled"] + c["failed"] == c["stored"] >= 300 * len(summary["increments"]) >= 900
    stored = dataset.read([run_dir / "data"])
    keys = stored.state_keys()  # a fleet's rigs each number their states from 0; (episode, state id) names one
    assert len(keys) == len(np.unique(keys, axis=0)) == c["states_sent"]  # each state once, none lost
    for episode in np.unique(keys[:, 0]):  # and none missing inside an episode: its ids run on without a gap
        ids = np.sort(keys[keys[:, 0] == episode, 1])
        np.testing.assert_array_equal(ids, np.arange(ids[0], ids[0] + len(ids)))
    assert set(stored.solver_names()) <= {"nmpc", "lmpc", "none"}
    assert np.all(stored.policy_version >= 0)


@pytest.mark.integration
@pytest.mark.timeout(2400)  # the shared run's setup counts here: minutes, more on a slow machine
def test_malformed_payloads_on_every_key_are_rejected_and_counted(dagger_run):
    summary, injected = dagger_run.summary, dagger_run.injected
    assert len(injected) == 6
    by_role = summary["rejected_by_role"]
    # labeler: 4 bad payloads + a NaN state on states/, 4 on control; learner: 4 + a NaN row on labels/, 4 on control;
    # actor: the same labels and control payloads; evaluator: weights and control; dagger: weights, eval, metrics.
    assert by_role["labeler"] >= 9 and by_role["learner"] >= 9 and by_role["actor"] >= 13
    assert by_role["evaluator"] >= 8 and by_role["dagger"] >= 12
    assert summary["counts"]["rejected"] == sum(by_role.values())


@pytest.mark.integration
@pytest.mark.timeout(2400)  # the shared run's setup counts here: minutes, more on a slow machine
def test_a_killed_labeller_worker_is_restarted_and_its_states_labelled(dagger_run):
    summary, killed = dagger_run.summary, dagger_run.killed
    assert killed, "the run ended before a worker could be killed"
    assert summary["resubmitted"] >= 1
    assert summary["reconciled"]


@pytest.mark.integration
@pytest.mark.timeout(2400)  # the shared run's setup counts here: minutes, more on a slow machine
def test_the_main_job_prints_its_increments_and_the_network_against_the_expert(dagger_run):
    summary, out, run_dir = dagger_run.summary, dagger_run.out, dagger_run.run_dir
    assert f"{len(summary['increments'])} increments" in out and "totals reconcile" in out
    # the final comparison in labyrinth eval's table, beside the real rig's figures, its runs in comparison.md
    assert "| metric | network | expert | real rig: network (MoE) | real rig: NMPC |" in out
    assert "control input time" in out and "1 runs per controller, seeds 1000000 to 1000000" in out
    assert "| 1000000 |" in (run_dir / "comparison.md").read_text()
    assert set(summary["comparison"]) == {"network", "expert"}
    assert summary["final"]["distance"] == summary["comparison"]["network"]["distance"]
    assert summary["final_model"] == str(run_dir / "final.safetensors")
    assert (run_dir / "final.safetensors").exists() and (run_dir / "dagger_curve.png").exists()


def _long_dagger(run_dir, run_id: str, *extra: str) -> subprocess.Popen:
    """A dagger on `test` that would run for minutes (no increment, no distance target) unless stopped."""
    env = dict(os.environ, RAY_AUTH_MODE="disabled", PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        _cli("dagger", "--layout", "test", "--labelers", "1", "--increment", "100000", "--until-distance", "0",
             "--budget-s", "1500", "--eval-episodes", "1", "--timeout", "20", "--run-id", run_id,
             "--run-dir", str(run_dir), "--json", "--quiet", *extra),
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, text=True)


def _stored_some(run_dir, dagger: subprocess.Popen, timeout_s: float = 600) -> bool:
    """Wait until the learner has stored some labels (True) or the dagger ended (False); fail after ``timeout_s``."""
    def stored_or_ended() -> bool:
        shards = list((run_dir / "data").glob("*.lds"))
        return dagger.poll() is not None or bool(shards and shards[0].stat().st_size > 5000)

    wait_until(stored_or_ended, "the learner to store some labels", timeout_s=timeout_s, every_s=0.5)
    return dagger.poll() is None


@pytest.mark.integration
@pytest.mark.timeout(1500)
def test_a_role_that_keeps_dying_is_restarted_then_ends_the_run_with_an_error_and_keeps_what_was_stored(tmp_path):
    """The learner is killed once it has stored labels: dagger restarts it (--restarts 1, handed resume in its settings); killed
    again, it is out of restarts, and dagger stops the others, reports and exits 1."""
    run_dir, run_id = tmp_path / "run", f"dies-{os.getpid()}"
    dagger = _long_dagger(run_dir, run_id, "--final-episodes", "0", "--restarts", "1")
    try:
        first = recorded_pids(run_dir).get("learner") if _stored_some(run_dir, dagger) else None
        assert first is not None, "no learner stored labels (or none was recorded in pids.json)"
        os.kill(first, signal.SIGKILL)
        wait_until(lambda: recorded_pids(run_dir).get("learner") not in (None, first) or dagger.poll() is not None,
                   "the learner restarted", timeout_s=120)
        second = recorded_pids(run_dir).get("learner")
        assert dagger.poll() is None and second != first, "the dagger did not restart its learner"
        wait_until(lambda: (run_dir / "logs" / "learner.1.log").exists()
                   and "resumed" in (run_dir / "logs" / "learner.1.log").read_text(), "the restarted learner resumed",
                   timeout_s=120)
        os.kill(second, signal.SIGKILL)
        out, err = dagger.communicate(timeout=300)
    finally:
        _end_run(dagger, run_dir, run_id)
    assert _left(run_dir) == []
    assert dagger.returncode == 1, err[-2000:]
    assert "the learner process exited with status -9 after 1 restarts" in err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["end"] == "the learner process failed"
    assert [r["role"] for r in summary["restarts"]] == ["learner"]
    stored = dataset.read([run_dir / "data"])  # what was stored before the kills is still readable
    assert len(stored) > 0 and len(np.unique(stored.state_keys(), axis=0)) == len(stored)


@pytest.mark.integration
@pytest.mark.timeout(1500)
def test_sigterm_ends_the_run_in_order_and_keeps_everything(tmp_path):
    """`kill` on the dagger: the roles are stopped in order (no process left behind), the summary is written,
    the totals reconcile and it exits 130."""
    run_dir, run_id = tmp_path / "run", f"term-{os.getpid()}"
    dagger = _long_dagger(run_dir, run_id, "--final-episodes", "2")
    try:
        if _stored_some(run_dir, dagger):
            dagger.send_signal(signal.SIGTERM)
        out, err = dagger.communicate(timeout=300)
        left = _left(run_dir)  # what SIGTERM's orderly stop left behind: nothing
    finally:
        _end_run(dagger, run_dir, run_id)
    assert left == []
    assert dagger.returncode == 130, err[-2000:]
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["end"] == "interrupted by SIGTERM" and summary["interrupted"] == "SIGTERM"
    assert summary["reconciled"], summary["counts"]
    assert summary["comparison"] is None and summary["final"] is None  # not held up by the final comparison
    assert json.loads((run_dir / "summary.json").read_text())["counts"] == summary["counts"]
    stored = dataset.read([run_dir / "data"])
    assert len(stored) == summary["counts"]["stored"] > 0


def test_a_bad_start_is_refused_before_any_process_starts(tmp_path, capsys):
    from deploy.cli import main

    bad = tmp_path / "learner.json"
    bad.write_text('{"epochs_per_increment": 3}')
    assert main(["dagger", "--layout", "test", "--learner-config", str(bad), "--run-dir", str(tmp_path / "r")]) == 2
    assert "unknown key 'epochs_per_increment'" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
