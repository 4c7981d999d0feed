"""The labeller service over Zenoh: told to stop with no learner listening, it drops and counts what it
cannot deliver after a bound, instead of waiting for ever."""
from __future__ import annotations

import threading
import time

import numpy as np

from common import metrics as m, wire
from common.keys import Keys
from common.messages import STOP, Control, LabelledBatch, StateBatch
from common.transport import Bus, TransportConfig, open_session, router_config
from deploy.net import free_port
from labeler.dispatch import Dispatcher, LocalBackend
from labeler.service import LabelService

N = 8


class Echo:
    """A worker that labels every state with a fixed command at once."""

    def __init__(self):
        self.decoder = wire.Decoder(StateBatch, where="echo")

    def label_payload(self, payload: bytes) -> bytes:
        b = self.decoder.decode(payload, "states")
        n = len(b.states)
        return wire.encode(LabelledBatch(
            rig=b.rig, seq=b.seq, episode=b.episode, worker="echo", state_ids=b.state_ids, steps=b.steps,
            waypoints=b.waypoints, states=b.states, commands=np.zeros((n, 2), np.float32), solvers=("nmpc",) * n,
            statuses=("ok",) * n, solve_ms=np.ones(n, np.float32), warm=np.zeros(n, bool),
            policy_version=b.policy_version, sent=b.time, time=time.time(), urgent=b.urgent))


def _states(seq: int) -> StateBatch:
    return StateBatch(rig="rig-0", seq=seq, state_ids=np.arange(seq * N, (seq + 1) * N), episode=1,
                      steps=np.arange(N, dtype=np.int32), waypoints=np.zeros(N, np.int32),
                      states=np.zeros((N, 6), np.float32), policy_version=0, time=time.time(), urgent=False)


def test_a_stopped_labeller_without_a_learner_drops_and_counts_its_labels_after_the_bound():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(router_config(endpoint))
    keys = Keys("svc")
    try:
        bus = Bus.open(TransportConfig(connect=(endpoint,)), keys, role="labeler", process="lab-t")
        report = m.Reporter(bus, interval_s=3600)
        service = LabelService(bus, Dispatcher(LocalBackend({"w0": Echo()})), report, undelivered_after_s=0.5)
        service.start()
        result = {}
        thread = threading.Thread(target=lambda: result.update(service.run(idle_exit_s=0.2)), daemon=True)
        thread.start()
        with Bus.open(TransportConfig(connect=(endpoint,)), keys, role="actor", process="act-t") as peer:
            pub = peer.publisher(keys.states("rig-0"))
            peer.wait_for_subscribers(pub)
            peer.put(pub, _states(0))
            peer.put(pub, _states(1))
            time.sleep(1.0)  # labelled, and waiting: nobody listens on labels/rig-0 (not dropped before the stop)
            assert thread.is_alive() and service.report.counters.get(m.UNDELIVERED, 0) == 0
            peer.put(peer.publisher(keys.control), Control(command=STOP, role="*", time=time.time()))
            t0 = time.monotonic()
            thread.join(timeout=20)
            waited = time.monotonic() - t0
        bus.close()
    finally:
        router.close()
    assert not thread.is_alive(), "the labeller kept waiting for a learner after the stop"
    assert waited < 10
    assert service.report.counters[m.UNDELIVERED] == 2 * N
    assert service.report.counters.get(m.LABELLED, 0) == 0  # nothing counted as delivered


def test_a_batch_overtaken_on_the_way_is_labelled_and_a_repeat_is_not():
    """An urgent batch (an expert's turn, sent at a higher priority) can overtake the batches before it; those
    still arrive and must be labelled, not thrown away as repeats (they were, and the actor wrote them off)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(router_config(endpoint))
    keys = Keys("svc-order")
    try:
        with Bus.open(TransportConfig(connect=(endpoint,)), keys, role="labeler", process="lab-o") as bus:
            report = m.Reporter(bus, interval_s=3600)
            service = LabelService(bus, Dispatcher(LocalBackend({"w0": Echo()})), report)
            service.start()
            with Bus.open(TransportConfig(connect=(endpoint,)), keys, role="actor", process="act-o") as peer:
                pub = peer.publisher(keys.states("rig-0"))
                peer.wait_for_subscribers(pub)
                for seq in (0, 2, 1, 1):  # 2 overtakes 1; then 1 comes twice
                    peer.put(pub, _states(seq))
                deadline = time.monotonic() + 10
                while report.counters.get(m.STATES_RECEIVED, 0) < 3 * N or "labeler/duplicates" not in report.counters:
                    assert time.monotonic() < deadline, f"only {report.counters} after 10 s"
                    time.sleep(0.02)
            service.stopping.set()
    finally:
        router.close()
    assert report.counters[m.STATES_RECEIVED] == 3 * N
    assert report.counters["labeler/duplicates"] == 1
    assert report.gauges[m.GAPS] == 0
