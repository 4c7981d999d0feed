"""The learner service: every labelled pair stored as it arrives, a new version each increment,
published and served to late joiners, unlabelled states kept but never trained on."""
from __future__ import annotations

import threading
import time

import numpy as np

from common import dataset, metrics as m, modelfile, wire
from common.keys import Keys
from common.messages import STOP, Control, LabelledBatch, Weights
from common.transport import Bus, TransportConfig, open_session, router_config
from deploy.net import free_port
from learner.config import DaggerConfig, TrainConfig
from learner.dagger import DaggerLearner
from learner.service import LearnerService


def _labels(seq: int, n: int = 20, failed: int = 0) -> LabelledBatch:
    rng = np.random.default_rng(seq)
    states = rng.normal(0, 0.05, (n, 6)).astype(np.float32)
    commands = np.tanh(states[:, :2] * 10).astype(np.float32)
    solvers = ["nmpc"] * (n - failed) + ["none"] * failed
    commands[n - failed:] = np.nan
    return LabelledBatch(rig="rig-0", seq=seq, episode=1, worker="w0", state_ids=np.arange(seq * n, (seq + 1) * n),
                         steps=np.arange(n, dtype=np.int32), waypoints=np.zeros(n, np.int32), states=states,
                         commands=commands, solvers=tuple(solvers), statuses=("ok",) * n, solve_ms=np.ones(n, np.float32),
                         warm=np.ones(n, bool), policy_version=0, sent=0.0, time=time.time(), urgent=False)


def test_store_train_publish_and_serve(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(router_config(endpoint))
    keys = Keys("learn")
    cfg = DaggerConfig(increment_samples=50, first_epochs=3, epochs=2, min_steps=5,
                       train=TrainConfig(hidden_units=32, batch_size=32, validation_fraction=0.1))
    received: list[Weights] = []
    try:
        bus = Bus.open(TransportConfig(connect=(endpoint,)), keys, role="learner", process="learner-t")
        report = m.Reporter(bus, interval_s=3600)
        service = LearnerService(bus, DaggerLearner(cfg, board="test"), tmp_path, report)
        service.start()
        thread = threading.Thread(target=service.run, kwargs={"idle_exit_s": 0.3}, daemon=True)
        thread.start()
        with Bus.open(TransportConfig(connect=(endpoint,)), keys, role="labeler", process="lab-t") as peer:
            peer.subscribe(keys.weights, wire.Decoder(Weights), received.append)
            pub = peer.publisher(keys.labels("rig-0"))
            peer.wait_for_subscribers(pub)
            for seq in range(6):
                peer.put(pub, _labels(seq, failed=5 if seq == 0 else 0))
                time.sleep(0.05)
            deadline = time.monotonic() + 30
            while len(received) < 2 and time.monotonic() < deadline:
                time.sleep(0.1)
            latest = peer.query(keys.weights_latest, wire.Decoder(Weights))
            peer.put(peer.publisher(keys.control), Control(command=STOP, role="learner", time=time.time()))
            thread.join(timeout=30)
        totals = report.snapshot()
        bus.close()
    finally:
        router.close()
    assert totals[m.STORED] == 120  # every row, the 5 unlabelled ones too
    stored = dataset.read([tmp_path / "data"])
    assert len(stored) == 120 and int((~stored.trainable).sum()) == 5
    np.testing.assert_array_equal(np.sort(stored.state_id), np.arange(120))
    versions = [w.version for w in received]
    assert versions[:2] == [1, 2]
    assert latest is not None and latest.version == versions[-1]
    policy = modelfile.loads(latest.model, board="test")
    assert policy.meta.policy_version == latest.version and policy.meta.dataset_size >= 100
    assert sorted(p.name for p in (tmp_path / "weights").glob("*.safetensors"))[:2] == ["v0001.safetensors", "v0002.safetensors"]
    assert received[0].samples < received[1].samples  # trained on everything so far


def test_a_batch_delivered_twice_is_stored_once(tmp_path):
    """Recovering subscribers deliver at least once: a repeat is counted, not stored again."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(router_config(endpoint))
    try:
        with Bus.open(TransportConfig(connect=(endpoint,)), Keys("twice"), role="learner", process="learner-2") as bus:
            report = m.Reporter(bus, interval_s=3600)
            service = LearnerService(bus, DaggerLearner(DaggerConfig(increment_samples=10_000), board="test"), tmp_path,
                                     report)
            for seq in (0, 1, 0, 2, 1):
                service._store(_labels(seq))
            service.writer.close()
    finally:
        router.close()
    assert report.counters[m.STORED] == 60
    assert report.counters[m.DUPLICATES_IGNORED] == 40
    np.testing.assert_array_equal(np.sort(dataset.read([tmp_path / "data"]).state_id), np.arange(60))
