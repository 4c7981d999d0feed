"""Every subscriber of the rig actor, the learner and the labeller over a real Zenoh session: garbage of each sort
(tests/common/wire_samples.py) on every key the role subscribes to is counted by that subscription's decoder, by
reason, and the valid message sent after it is still handled; the actor counts replayed old weights as stale."""
from __future__ import annotations

import dataclasses
import hashlib
import threading
import time
from collections import Counter
from typing import Callable

import numpy as np
import pytest

from actors.sim.rig import SimRig
from actors.rig_actor import ActorConfig, PolicySlot, RigActor
from common.wire import metrics as m
from common.files import modelfile
from common import wire
from common.wire.keys import Keys
from common.wire.messages import Weights
from common.wire.transport import Bus, TransportConfig, open_session, router_config
from deploy.net import free_port
from labeler.dispatch import Dispatcher, LocalBackend
from labeler.service import LabelService
from learner.config import LearnerConfig, TrainConfig
from learner.online import OnlineLearner
from learner.service import LearnerService
from tests.common.wire.wire_samples import bad_payloads, example

TIMEOUT_S = 20.0


@dataclasses.dataclass
class Subscription:
    key: str
    decoder: wire.Decoder
    handled: list = dataclasses.field(default_factory=list)


class RecordingBus(Bus):
    """A bus that remembers each subscription, and notifies ``changed`` when one decodes or handles a payload."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.subscriptions: list[Subscription] = []
        self.changed = threading.Condition()

    def subscribe(self, key: str, decoder: wire.Decoder, on_message: Callable[..., None], **options) -> None:
        sub = Subscription(key, decoder)
        decode = decoder.decode

        def decode_and_notify(payload, where=""):
            try:
                return decode(payload, where)
            finally:
                with self.changed:
                    self.changed.notify_all()

        def handle_and_notify(message, *payload):
            try:
                on_message(message, *payload)
            finally:
                with self.changed:
                    sub.handled.append(message)
                    self.changed.notify_all()

        decoder.decode = decode_and_notify
        self.subscriptions.append(sub)
        super().subscribe(key, decoder, handle_and_notify, **options)

    def wait_for(self, condition: Callable[[], bool], what: str) -> None:
        with self.changed:
            assert self.changed.wait_for(condition, timeout=TIMEOUT_S), f"waited {TIMEOUT_S} s for {what}"


@pytest.fixture(scope="module")
def endpoint():
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(router_config(ep))
    try:
        yield ep
    finally:
        router.close()


def _policy(board: str, version: int) -> modelfile.PolicyWeights:
    arch = modelfile.Architecture(hidden=(16, 16))
    meta = modelfile.ModelMeta(board=board, dataset_size=0, policy_version=version)
    rng = np.random.default_rng(version)
    return modelfile.random_policy(arch, np.zeros(6, np.float32), np.ones(6, np.float32), meta, rng)


def _weights(board: str, version: int) -> Weights:
    model = modelfile.dumps(_policy(board, version))
    return example("weights", version=version, model=model, sha256=hashlib.sha256(model).hexdigest(), board=board)


class _NoWorker:
    def label_payload(self, payload: bytes) -> bytes:
        raise AssertionError("the service was never run; nothing is labelled")


def _start(role: str, bus: RecordingBus, test_board, tmp_path):
    report = m.Reporter(bus, interval_s=3600)
    if role == "actor":
        slot = PolicySlot(_policy(test_board.name, 0), board=test_board.name, inference="numpy")
        service = RigActor(bus, SimRig(test_board), slot, ActorConfig(), report, run=bus.keys.run, name="rig-x")
    elif role == "learner":
        config = LearnerConfig(train=TrainConfig(hidden_units=16))
        service = LearnerService(bus, OnlineLearner(config, board=test_board.name), tmp_path, report)
    else:
        service = LabelService(bus, Dispatcher(LocalBackend({"w0": _NoWorker()})), report)
    service.start()
    return service, report


def _valid(kind: str, board: str):
    return _weights(board, 1) if kind == "weights" else example(kind)


@pytest.mark.parametrize("role, subscribed", [
    ("actor", {"labels", "weights", "control"}),
    ("learner", {"labels", "control"}),
    ("labeler", {"states", "control", "wanted"}),
])
def test_garbage_on_every_key_a_role_subscribes_to_is_counted_and_the_role_keeps_working(
        role, subscribed, endpoint, test_board, tmp_path):
    keys = Keys(f"fuzz-{role}")
    bus = RecordingBus.open(TransportConfig(connect=(endpoint,)), keys, role=role, process=f"{role}-fuzzed")
    service = None
    try:
        service, report = _start(role, bus, test_board, tmp_path)
        kinds = {next(iter(s.decoder.accepts)) for s in bus.subscriptions}
        assert kinds == subscribed and len(bus.subscriptions) == len(subscribed)
        with Bus.open(TransportConfig(connect=(endpoint,)), keys, role="fuzzer", process="fuzzer") as peer:
            for sub in bus.subscriptions:
                (kind,) = sub.decoder.accepts
                garbage = bad_payloads(kind, sub.decoder.max_bytes[kind])
                publisher = peer.publisher(sub.key.replace("*", "rig-x"))
                assert peer.wait_for_subscribers(publisher, give_up=_after(TIMEOUT_S))
                for payload, _ in garbage.values():
                    publisher.put(payload)
                valid = _valid(kind, test_board.name)
                peer.put(publisher, valid)
                bus.wait_for(lambda: sub.handled, f"the valid {kind} message on {sub.key} after the garbage")
                assert sub.decoder.rejected == Counter(reason for _, reason in garbage.values()), sub.key
                assert [type(h) for h in sub.handled] == [type(valid)]
                if kind == "weights":  # replays of an old version: ignored, and counted
                    for version in (1, 0):
                        peer.put(publisher, _weights(test_board.name, version))
                    bus.wait_for(lambda: len(sub.handled) == 3, "the replayed weights")
                    assert service.slot.latest_seen == 1 and report.counters[m.WEIGHTS_STALE] == 2
        assert service.stopping.is_set()  # the Control(stop) each role was sent after the garbage reached it
        assert report.snapshot()[m.REJECTED] == sum(s.decoder.rejected_total for s in bus.subscriptions)
    finally:
        if service is not None:
            service.stopping.set()
        bus.close()


def _after(seconds: float) -> Callable[[], bool]:
    deadline = time.monotonic() + seconds
    return lambda: time.monotonic() > deadline
