"""The learner service, over the in-process bus (and once over Zenoh): every labelled pair stored as it arrives,
a new version each increment, published and served to late joiners, unlabelled states kept but never trained on."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from common.files import dataset, modelfile
from common.wire import metrics as m
from common import wire
from common.wire.keys import Keys
from common.wire.messages import STOP, Control, LabelledBatch, Weights
from learner.config import LearnerConfig, TrainConfig
from learner.online import OnlineLearner
from learner.service import LearnerService
from tests.buses import KINDS, Network
from tests.waiting import wait_until


def _labels(seq: int, n: int = 20, failed: int = 0) -> LabelledBatch:
    rng = np.random.default_rng(seq)
    states = rng.normal(0, 0.05, (n, 6)).astype(np.float32)
    commands = np.tanh(states[:, :2] * 10).astype(np.float32)
    solvers = ["nmpc"] * (n - failed) + ["none"] * failed
    commands[n - failed:] = np.nan
    return LabelledBatch(rig="rig-0", seq=seq, episode=1, worker="w0", teacher="mpc@0123456789", state_ids=np.arange(seq * n, (seq + 1) * n),
                         steps=np.arange(n, dtype=np.int32), waypoints=np.zeros(n, np.int32), states=states,
                         commands=commands, solvers=tuple(solvers), statuses=("ok",) * n, solve_ms=np.ones(n, np.float32),
                         warm=np.ones(n, bool), policy_version=0, sent=0.0, time=time.time(), urgent=False)


class Received:
    """The weights one subscriber got, and a condition to wait on them."""

    def __init__(self):
        self.weights: list[Weights] = []
        self.changed = threading.Condition()

    def __call__(self, message: Weights) -> None:
        with self.changed:
            self.weights.append(message)
            self.changed.notify_all()


@pytest.mark.parametrize("kind", KINDS)
def test_store_train_publish_and_serve(tmp_path, kind):
    keys = Keys("learn")
    cfg = LearnerConfig(increment_samples=50, first_epochs=3, epochs=2, min_steps=5,
                       train=TrainConfig(hidden_units=32, batch_size=32, validation_fraction=0.1))
    received = Received()
    with Network(kind) as net:
        bus = net.bus(keys, role="learner", process="learner-t")
        report = m.Reporter(bus, interval_s=3600)
        service = LearnerService(bus, OnlineLearner(cfg, board="test"), tmp_path, report)
        service.start()
        thread = threading.Thread(target=service.run, kwargs={"idle_exit_s": 0.3}, daemon=True)
        thread.start()
        peer = net.bus(keys, role="labeler", process="lab-t")
        peer.subscribe(keys.weights, wire.Decoder(Weights), received)
        pub = peer.publisher(keys.labels("rig-0"))
        assert peer.wait_for_subscribers(pub, give_up=lambda: not thread.is_alive())
        for increment, seqs in enumerate(((0, 1, 2), (3, 4, 5))):  # 55 trainable pairs, then 60 more
            for seq in seqs:
                peer.put(pub, _labels(seq, failed=5 if seq == 0 else 0))
            wait_until(lambda: len(received.weights) > increment, f"version {increment + 1}", changed=received.changed)
        latest = peer.query(keys.weights_latest, wire.Decoder(Weights))
        peer.put(peer.publisher(keys.control), Control(command=STOP, role="learner", time=time.time()))
        thread.join(timeout=30)
        totals = report.snapshot()
    assert not thread.is_alive()
    assert totals[m.STORED] == 120  # every row, the 5 unlabelled ones too
    stored = dataset.read([tmp_path / "data"])
    assert len(stored) == 120 and int((~stored.trainable).sum()) == 5
    np.testing.assert_array_equal(np.sort(stored.state_id), np.arange(120))
    assert stored.teacher_counts() == {"mpc@0123456789": 120}  # each row names the labels' teacher
    versions = [w.version for w in received.weights]
    assert versions[:2] == [1, 2]
    assert latest is not None and latest.version == versions[-1]
    policy = modelfile.loads(latest.model, board="test")
    assert policy.meta.policy_version == latest.version and policy.meta.dataset_size >= 100
    assert sorted(p.name for p in (tmp_path / "weights").glob("*.safetensors"))[:2] == ["v0001.safetensors", "v0002.safetensors"]
    first, second = received.weights[:2]
    assert first.samples == 55 and second.samples == 115  # trained on everything so far
    training = policy.meta.training  # what the message carries is the model file's own record
    assert latest.train_s == training["train_s"] > 0 and latest.loss == training["train_loss"] > 0


def test_a_batch_delivered_twice_is_stored_once(tmp_path):
    """Recovering subscribers deliver at least once: a repeat is counted, not stored again."""
    with Network() as net:
        bus = net.bus(Keys("twice"), role="learner", process="learner-2")
        report = m.Reporter(bus, interval_s=3600)
        service = LearnerService(bus, OnlineLearner(LearnerConfig(increment_samples=10_000), board="test"), tmp_path,
                                 report)
        for seq in (0, 1, 0, 2, 1):
            service._store(_labels(seq))
        service.writer.close()
    assert report.counters[m.STORED] == 60
    assert report.counters[m.DUPLICATES_IGNORED] == 40
    np.testing.assert_array_equal(np.sort(dataset.read([tmp_path / "data"]).state_id), np.arange(60))


def test_a_batch_missing_for_a_while_is_asked_for_until_it_comes(tmp_path):
    """Zenoh's recovery can miss batches (a restarted subscriber's history, learner/service.py): the learner asks
    the labeller for a number missing WANT_AFTER_S, again later, and no more once it has come."""
    from common.wire.messages import Wanted
    from learner.service import WANT_AFTER_S, WANT_TIMES

    keys = Keys("wants")
    asked: list[Wanted] = []
    with Network() as net:
        bus = net.bus(keys, role="learner", process="learner-w")
        report = m.Reporter(bus, interval_s=3600)
        service = LearnerService(bus, OnlineLearner(LearnerConfig(increment_samples=10_000), board="test"), tmp_path,
                                 report)
        peer = net.bus(keys, role="labeler", process="lab-w")
        peer.subscribe(keys.wanted, wire.Decoder(Wanted), asked.append)
        for seq in (0, 1, 4, 3):  # 2 has not come
            service._store(_labels(seq))
        t0 = 1000.0
        service._want(now=t0)
        service._want(now=t0 + WANT_AFTER_S - 1.0)
        assert asked == [] and report.gauges[m.MISSING] == 1  # a late batch is not asked for at once
        service._want(now=t0 + WANT_AFTER_S + 0.1)
        wait_until(lambda: len(asked) == 1, "the first ask")
        assert asked[0].rig == "rig-0" and asked[0].seqs.tolist() == [2]
        for k in range(2, WANT_TIMES + 3):
            service._want(now=t0 + k * WANT_AFTER_S + 0.1)
        wait_until(lambda: len(asked) == WANT_TIMES, f"{WANT_TIMES} asks in all")
        service._store(_labels(2))
        service._want(now=t0 + 100.0)
        service.writer.close()
    assert len(asked) == WANT_TIMES and report.counters[m.WANTED] == WANT_TIMES
    assert report.gauges[m.MISSING] == 0 and report.counters[m.STORED] == 100


class _MissesBatch2(LearnerService):
    """Never sees the first arrival of rig-0's batch 2 (as a restarted learner's Zenoh history can miss it)."""

    missed = False

    def _store(self, labels: LabelledBatch) -> None:
        if labels.seq == 2 and not self.missed:
            self.missed = True
            return
        super()._store(labels)


@pytest.mark.parametrize("kind", KINDS)
def test_a_missed_batch_is_asked_for_and_the_labeller_service_publishes_it_again(tmp_path, kind, monkeypatch):
    """The learner and the labeller service themselves, over the bus: the batch the learner missed comes again."""
    from learner import service as learner_service
    from labeler.dispatch import Dispatcher, LocalBackend
    from labeler.service import LabelService
    from tests.labeler.test_service import Echo, _states

    monkeypatch.setattr(learner_service, "WANT_AFTER_S", 0.3)
    keys = Keys("missed")
    with Network(kind) as net:
        lab_bus = net.bus(keys, role="labeler", process="lab-m")
        lab_report = m.Reporter(lab_bus, interval_s=3600)
        labeller = LabelService(lab_bus, Dispatcher(LocalBackend({"w0": Echo()})), lab_report)
        labeller.start()
        lab_thread = threading.Thread(target=labeller.run, kwargs={"idle_exit_s": 0.2}, daemon=True)
        lab_thread.start()
        bus = net.bus(keys, role="learner", process="learner-m")
        report = m.Reporter(bus, interval_s=3600)
        learner = _MissesBatch2(bus, OnlineLearner(LearnerConfig(increment_samples=10_000), board="test"), tmp_path,
                                report)
        learner.start()
        thread = threading.Thread(target=learner.run, kwargs={"idle_exit_s": 0.3}, daemon=True)
        thread.start()
        actor = net.bus(keys, role="actor", process="act-m")
        states = actor.publisher(keys.states("rig-0"))
        assert actor.wait_for_subscribers(states, give_up=lambda: not lab_thread.is_alive())
        for seq in range(5):
            actor.put(states, _states(seq))
        wait_until(lambda: report.counters.get(m.STORED, 0) == 5 * 8, "all five batches stored, the missed one too")
        control = actor.publisher(keys.control)
        actor.put(control, Control(command=STOP, role="labeler", time=time.time()))
        lab_thread.join(timeout=20)
        actor.put(control, Control(command=STOP, role="learner", time=time.time()))
        thread.join(timeout=30)
    assert learner.missed and report.counters[m.WANTED] >= 1 and lab_report.counters[m.REPUBLISHED] >= 1
    stored = dataset.read([tmp_path / "data"])
    np.testing.assert_array_equal(np.sort(stored.state_id), np.arange(40))  # each state once
