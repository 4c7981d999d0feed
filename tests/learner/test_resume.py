"""A learner that died goes on where it stopped: its pairs, its newest version, and no batch stored twice.

Over the in-process loopback bus; the restart itself (``labyrinth dagger`` handing a new learner ``resume`` in its settings) is in
the integration drill.
"""
from __future__ import annotations

import threading
import time
from dataclasses import replace

import numpy as np

from actors.rig_actor import initial_policy
from common.files import dataset, modelfile
from common.wire import metrics as m
from common.wire.keys import Keys
from common.wire.loopback import Loopback
from common.wire.messages import STOP, Control, LabelledBatch
from learner.config import LearnerConfig, TrainConfig
from learner.online import OnlineLearner
from learner.resume import LEDGER, read_ledger
from learner.service import LearnerService

KEYS = Keys("resume")
CFG = LearnerConfig(increment_samples=10_000, train=TrainConfig(hidden_units=32))
N = 8


def _labels(seq: int, rig: str = "rig-0") -> LabelledBatch:
    rng = np.random.default_rng(seq)
    states = rng.normal(0, 0.05, (N, 6)).astype(np.float32)
    return LabelledBatch(rig=rig, seq=seq, episode=7, worker="w0", teacher="mpc@0123456789", state_ids=np.arange(seq * N, (seq + 1) * N),
                         steps=np.arange(N, dtype=np.int32), waypoints=np.zeros(N, np.int32), states=states,
                         commands=np.tanh(states[:, :2]).astype(np.float32), solvers=("nmpc",) * N,
                         statuses=("ok",) * N, solve_ms=np.ones(N, np.float32), warm=np.ones(N, bool), policy_version=0,
                         sent=0.0, time=time.time(), urgent=False)


def _serve(run_dir, batches, *, resume_run: bool) -> tuple[LearnerService, dict]:
    """A learner service over the loopback that receives ``batches``, then a stop; its service and totals."""
    net = Loopback()
    with net.bus(KEYS, role="learner", process="learner-t") as bus, \
            net.bus(KEYS, role="labeler", process="lab-t") as peer:
        report = m.Reporter(bus, interval_s=3600)
        service = LearnerService(bus, OnlineLearner(CFG, board="test"), run_dir, report, resume_run=resume_run)
        service.start()
        thread = threading.Thread(target=service.run, kwargs={"idle_exit_s": 0.2}, daemon=True)
        thread.start()
        pub = peer.publisher(KEYS.labels("rig-0"))
        for labels in batches:
            peer.put(pub, labels)
        peer.put(peer.publisher(KEYS.control), Control(command=STOP, role="learner", time=time.time()))
        thread.join(timeout=30)
        assert not thread.is_alive()
        return service, report.snapshot()


def test_a_resumed_learner_holds_what_it_stored_and_its_version(tmp_path):
    _serve(tmp_path, [_labels(s) for s in range(5)], resume_run=False)
    policy = initial_policy("test", half_extent=np.array([0.1, 0.1]), tilt_max=np.array([0.05, 0.05]), seed=0)
    policy = replace(policy, meta=replace(policy.meta, policy_version=3, dataset_size=24))
    modelfile.save(tmp_path / "weights" / "v0003.safetensors", policy)

    # The labeller's cache sends batches 3 and 4 again after the restart; 5 is new.
    service, totals = _serve(tmp_path, [_labels(3), _labels(4), _labels(5)], resume_run=True)
    assert service.resumed.samples == 5 * N and service.resumed.version == 3
    assert service.learner.version == 3  # the next one published is v4
    assert service.learner.size == 6 * N and service.learner.since_training == 6 * N - 24
    # stored counts every incarnation's rows (what the shards hold), so that a restart does not hide them
    assert totals[m.STORED] == 6 * N and totals[m.DUPLICATES_IGNORED] == 2 * N
    stored = dataset.read([tmp_path / "data"])
    np.testing.assert_array_equal(np.sort(stored.state_id), np.arange(6 * N))
    assert [seq for _, seq, _ in read_ledger(tmp_path / "data")] == [0, 1, 2, 3, 4, 5]


def test_a_batch_stored_but_not_in_the_ledger_is_not_stored_again(tmp_path):
    """The learner died between a batch's shard frame and its ledger line: the shards' state ids catch the repeat,
    which writes the missing line (else the run's accounting, batch by batch, finds the batch lost)."""
    _serve(tmp_path, [_labels(s) for s in range(3)], resume_run=False)
    ledger = tmp_path / "data" / LEDGER
    lines = ledger.read_text().splitlines()
    ledger.write_text("\n".join(lines[:-1]) + "\n" + lines[-1][:5])  # batch 2's line torn mid-write
    _, totals = _serve(tmp_path, [_labels(2), _labels(3)], resume_run=True)
    assert totals[m.STORED] == 4 * N and totals[m.DUPLICATES_IGNORED] == N
    stored = dataset.read([tmp_path / "data"])
    assert len(stored) == 4 * N and len(np.unique(stored.state_id)) == 4 * N
    assert [(seq, rows) for _, seq, rows in read_ledger(tmp_path / "data")] == [(0, N), (1, N), (2, N), (3, N)]


def test_without_resume_a_new_learner_starts_empty(tmp_path):
    _serve(tmp_path, [_labels(s) for s in range(2)], resume_run=False)
    service, totals = _serve(tmp_path, [_labels(1)], resume_run=False)
    assert service.resumed is None and service.learner.size == N and totals[m.STORED] == N


def test_the_ledger_catches_repeats_older_than_the_rows_remembered(tmp_path, monkeypatch):
    import learner.resume

    _serve(tmp_path, [_labels(s) for s in range(5)], resume_run=False)
    monkeypatch.setattr(learner.resume, "RECENT_ROWS", N)  # only batch 4's state ids are remembered
    _, totals = _serve(tmp_path, [_labels(1), _labels(5)], resume_run=True)
    assert totals[m.STORED] == 6 * N and totals[m.DUPLICATES_IGNORED] == N
