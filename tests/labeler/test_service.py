"""The labeller service, over the in-process bus (and once over Zenoh): told to stop with no learner listening,
it drops and counts what it cannot deliver after a bound instead of waiting for ever; batches that overtake
each other are all labelled and a repeat is not; the states' payload reaches the workers as it was sent, and a
malformed one is counted and never dispatched."""
from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest

from common import codec, wire
from common.wire import metrics as m
from common.wire.keys import Keys
from common.wire.messages import STOP, Control, LabelledBatch, StateBatch
from labeler.dispatch import Dispatcher, LocalBackend
from labeler.service import LabelService
from tests.buses import KINDS, Network
from tests.waiting import wait_until

N = 8


class Echo:
    """A worker that labels every state with a fixed command at once; keeps the payloads it was given."""

    def __init__(self):
        self.decoder = wire.Decoder(StateBatch, where="echo")
        self.payloads: list[bytes] = []

    def label_payload(self, payload: bytes) -> bytes:
        self.payloads.append(payload)
        b = self.decoder.decode(payload, "states")
        n = len(b.states)
        return wire.encode(LabelledBatch(
            rig=b.rig, seq=b.seq, episode=b.episode, worker="echo", teacher="mpc@0123456789", state_ids=b.state_ids, steps=b.steps,
            waypoints=b.waypoints, states=b.states, commands=np.zeros((n, 2), np.float32), solvers=("nmpc",) * n,
            statuses=("ok",) * n, solve_ms=np.ones(n, np.float32), warm=np.zeros(n, bool),
            policy_version=b.policy_version, sent=b.time, time=time.time(), urgent=b.urgent))


class SlowEcho(Echo):
    """An Echo that takes ``call_s`` per call and counts its seconds in calls as a LabelWorker does."""

    def __init__(self, call_s: float):
        super().__init__()
        self.per_call_s = call_s
        self.call_s = 0.0

    def label_payload(self, payload: bytes) -> bytes:
        t0 = time.perf_counter()
        time.sleep(self.per_call_s)
        out = super().label_payload(payload)
        self.call_s += time.perf_counter() - t0
        return out

    def stats(self) -> dict:
        return {"call_s": self.call_s}


def _states(seq: int) -> StateBatch:
    return StateBatch(rig="rig-0", seq=seq, state_ids=np.arange(seq * N, (seq + 1) * N), episode=1,
                      steps=np.arange(N, dtype=np.int32), waypoints=np.zeros(N, np.int32),
                      states=np.zeros((N, 6), np.float32), policy_version=0, time=time.time(), urgent=False)


def _service(net: Network, keys: Keys, worker=None, **options) -> tuple[LabelService, m.Reporter]:
    bus = net.bus(keys, role="labeler", process="lab-t")
    report = m.Reporter(bus, interval_s=3600)
    service = LabelService(bus, Dispatcher(LocalBackend({"w0": worker or Echo()})), report, **options)
    service.start()
    return service, report


def _learner_and_actor(net: Network, keys: Keys, got: list, service_thread: threading.Thread):
    """A learner whose labels go to ``got``, and an actor's bus with its states publisher, heard by the service."""
    learner = net.bus(keys, role="learner", process="learner-t")
    learner.subscribe(keys.labels("rig-0"), wire.Decoder(LabelledBatch), got.append)
    peer = net.bus(keys, role="actor", process="act-t")
    pub = peer.publisher(keys.states("rig-0"))
    assert peer.wait_for_subscribers(pub, give_up=lambda: not service_thread.is_alive())
    return learner, peer, pub


def _run(service: LabelService, result: dict) -> threading.Thread:
    thread = threading.Thread(target=lambda: result.update(service.run(idle_exit_s=0.2)), daemon=True)
    thread.start()
    return thread


def test_a_stopped_labeller_without_a_learner_drops_and_counts_its_labels_after_the_bound():
    keys = Keys("svc")
    with Network() as net:
        service, report = _service(net, keys, undelivered_after_s=0.3)
        thread = _run(service, {})
        peer = net.bus(keys, role="actor", process="act-t")
        pub = peer.publisher(keys.states("rig-0"))
        assert peer.wait_for_subscribers(pub, give_up=lambda: not thread.is_alive())
        peer.put(pub, _states(0))
        peer.put(pub, _states(1))
        wait_until(lambda: report.counters.get(m.STATES_RECEIVED) == 2 * N and service.dispatcher.pending_states == N,
                   "the first batch labelled (its labels wait for a learner, the second batch behind them)")
        thread.join(timeout=0.6)  # twice the bound: nobody listens on labels/rig-0, and it is not stopping
        assert thread.is_alive() and report.counters.get(m.UNDELIVERED, 0) == 0
        peer.put(peer.publisher(keys.control), Control(command=STOP, role="*", time=time.time()))
        t0 = time.monotonic()
        thread.join(timeout=20)
        waited = time.monotonic() - t0
    assert not thread.is_alive(), "the labeller kept waiting for a learner after the stop"
    assert waited < 10
    assert report.counters[m.UNDELIVERED] == 2 * N
    assert report.counters.get(m.LABELLED, 0) == 0  # nothing counted as delivered


@pytest.mark.parametrize("kind", KINDS)
def test_a_batch_overtaken_on_the_way_is_labelled_and_a_repeat_is_not(kind):
    """An urgent batch (an expert's turn, sent at a higher priority) can overtake the batches before it; those
    still arrive and must be labelled, not thrown away as repeats (they were, and the actor wrote them off)."""
    keys = Keys("svc-order")
    with Network(kind) as net:
        service, report = _service(net, keys)
        peer = net.bus(keys, role="actor", process="act-o")
        pub = peer.publisher(keys.states("rig-0"))
        assert peer.wait_for_subscribers(pub, give_up=lambda: False)
        for seq in (0, 2, 1, 1):  # 2 overtakes 1; then 1 comes twice
            peer.put(pub, _states(seq))
        wait_until(lambda: report.counters.get(m.STATES_RECEIVED, 0) >= 3 * N and "labeler/duplicates" in report.counters,
                   "three batches and a repeat")
        service.stopping.set()
    assert report.counters[m.STATES_RECEIVED] == 3 * N
    assert report.counters["labeler/duplicates"] == 1
    assert report.gauges[m.GAPS] == 0


def test_the_states_payload_reaches_the_worker_as_sent_and_a_malformed_one_never_does():
    """The service forwards the bytes it received (it validated them) instead of encoding the batch again: a
    payload whose map is in another order, valid all the same, reaches the worker byte for byte."""
    keys = Keys("svc-bytes")
    echo = Echo()
    body = {f: getattr(_states(0), f) for f in reversed([f.name for f in dataclasses.fields(StateBatch)])}
    reordered = codec.encode({"body": body, "v": StateBatch.VERSION, "kind": StateBatch.KIND})
    assert reordered != wire.encode(_states(0))
    with Network() as net:
        service, report = _service(net, keys, worker=echo)
        result: dict = {}
        thread = _run(service, result)
        learner = net.bus(keys, role="learner", process="learner-t")
        labels: list[LabelledBatch] = []
        learner.subscribe(keys.all_labels, wire.Decoder(LabelledBatch), labels.append)
        peer = net.bus(keys, role="actor", process="act-b")
        pub = peer.publisher(keys.states("rig-0"))
        assert peer.wait_for_subscribers(pub, give_up=lambda: False)
        pub.put(b"\xc1 not a message")
        pub.put(codec.encode({"kind": StateBatch.KIND, "v": StateBatch.VERSION, "body": {**body, "seq": -1}}))
        pub.put(reordered)
        wait_until(lambda: len(labels) == 1, "the labels of the one valid batch")
        peer.put(peer.publisher(keys.control), Control(command=STOP, role="*", time=time.time()))
        thread.join(timeout=20)
    assert echo.payloads == [reordered]
    assert service.bus.rejected == 2 and result[m.REJECTED] == 2
    assert report.counters[m.STATES_RECEIVED] == N and labels[0].seq == 0


def test_a_restarted_service_counts_each_batch_once_and_no_gap_for_what_its_predecessor_saw(tmp_path):
    """Issue 32: after a restart the new service labels the batches the actor's cache still holds, some of
    which the dead one had published. With the journal its labelled count spans both incarnations, each batch
    once (the repeats are relabelled, published for the learner, and counted apart), and the numbers the dead one
    saw are no gaps (a restarted service counted 2,369 gaps where nothing was lost)."""
    from labeler.journal import Journal

    keys = Keys("svc-journal")

    def incarnation(batches: list[int], carried: dict) -> tuple[m.Reporter, list]:
        with Network() as net:
            bus = net.bus(keys, role="labeler", process=f"lab-{len(carried)}")
            report = m.Reporter(bus, interval_s=3600)
            report.counters.update(carried)
            journal = Journal(tmp_path / "labeler")
            service = LabelService(bus, Dispatcher(LocalBackend({"w0": Echo()})), report, journal=journal)
            service.start()
            learner = net.bus(keys, role="learner", process="learner-t")
            labels: list[LabelledBatch] = []
            learner.subscribe(keys.all_labels, wire.Decoder(LabelledBatch), labels.append)
            result: dict = {}
            thread = _run(service, result)
            peer = net.bus(keys, role="actor", process="act-j")
            pub = peer.publisher(keys.states("rig-0"))
            assert peer.wait_for_subscribers(pub, give_up=lambda: False)
            for seq in batches:
                peer.put(pub, _states(seq))
            wait_until(lambda: len(labels) == len(batches), "every batch labelled and published")
            service.stopping.set()
            thread.join(timeout=20)
            journal.close()
        return report, labels

    first, _ = incarnation(list(range(40, 45)), {})  # a run's numbers go on from where it was
    carried = dict(first.counters)
    del carried[m.LABELLED]  # as if its last report before the kill had not been kept: the journal knows
    second, labels = incarnation(list(range(43, 47)), carried)
    assert len(labels) == 4, "the repeats are published again, for a learner that may have missed them"
    assert second.counters[m.LABELLED] == 7 * N
    assert second.counters[m.RELABELLED] == 2 * N
    assert second.gauges[m.GAPS] == 40  # 0-39 never came to either; 43 and 44 are no gaps


def test_batches_a_learner_asks_for_are_published_again_while_held_and_at_most_a_few_times():
    from common.wire.messages import Wanted
    from labeler.service import REPUBLISH_TIMES

    keys = Keys("wanted")
    got: list[LabelledBatch] = []
    with Network() as net:
        service, report = _service(net, keys)
        thread = _run(service, {})
        learner, peer, pub = _learner_and_actor(net, keys, got, thread)
        for seq in (0, 1):
            peer.put(pub, _states(seq))
        wait_until(lambda: len(got) == 2, "both batches labelled")
        asks = learner.publisher(keys.wanted)
        for _ in range(REPUBLISH_TIMES + 2):
            learner.put(asks, Wanted(rig="rig-0", seqs=np.array([1, 7]), time=time.time()))  # 7 was never sent
        wait_until(lambda: report.counters.get(m.NOT_HELD, 0) == REPUBLISH_TIMES + 2 + 2, "every ask answered")
        learner.put(asks, Wanted(rig="rig-9", seqs=np.array([0]), time=time.time()))  # a rig it never labelled
        wait_until(lambda: report.counters.get(m.NOT_HELD, 0) == REPUBLISH_TIMES + 5, "the unknown rig's ask")
        peer.put(peer.publisher(keys.control), Control(command=STOP, role="*", time=time.time()))
        thread.join(timeout=20)
    assert [b.seq for b in got] == [0, 1] + [1] * REPUBLISH_TIMES  # the same labels, published again
    assert all(np.array_equal(b.commands, got[1].commands) and b.state_ids.tolist() == got[1].state_ids.tolist()
               for b in got[2:])
    assert report.counters[m.REPUBLISHED] == REPUBLISH_TIMES and report.counters[m.LABELLED] == 2 * N


def test_where_the_pools_time_goes_solves_within_calls_within_spans_in_flight():
    """The service counts the solves (busy_s, from the labels), reads the workers' own seconds in calls (call_s) at
    the end, and counts the dispatcher's spans with a call in flight (occupied_s): each within the next."""
    keys = Keys("svc-time")
    worker = SlowEcho(0.03)
    got: list[LabelledBatch] = []
    with Network() as net:
        service, report = _service(net, keys, worker=worker)
        thread = _run(service, {})
        _, peer, pub = _learner_and_actor(net, keys, got, thread)
        for seq in range(3):
            peer.put(pub, _states(seq))
        wait_until(lambda: len(got) == 3, "three batches labelled")
        service.stopping.set()
        thread.join(timeout=20)
    assert not thread.is_alive()
    busy, call, occupied = report.counters[m.BUSY_S], report.counters[m.CALL_S], report.counters[m.OCCUPIED_S]
    assert busy == pytest.approx(3 * N * 1e-3)  # the labels' solve_ms: 1 ms a state
    assert call == pytest.approx(worker.call_s) and call >= 3 * 0.03  # what the worker counted, read after the drain
    assert busy < call <= occupied + 1e-3


def test_the_seconds_in_calls_add_up_over_a_workers_restart():
    """A restarted worker counts its seconds in calls from 0 again: the service adds what each worker added since
    the last read, so the pool's call_s keeps the seconds of the worker's first life (it read the current
    figure alone, and a restart took them off)."""
    keys = Keys("svc-restart")
    figures = {"w0": {"call_s": 2.0}, "w1": {"call_s": 1.0}}
    with Network() as net:
        service, report = _service(net, keys, worker=SlowEcho(0.0))
        service._stats = lambda: figures
        service._read_calls()
        figures["w0"]["call_s"], figures["w1"]["call_s"] = 3.5, 1.25
        service._read_calls()
        figures["w0"]["call_s"] = 0.5  # w0 restarted
        service._read_calls()
        service.stopping.set()
    assert report.counters[m.CALL_S] == pytest.approx(3.5 + 1.25 + 0.5)


class PolledBackend(LocalBackend):
    """Workers in this process with a pool's two ways to their figures: one that waits (for a drained pool) and
    one that does not (for the service's loop)."""

    def __init__(self, workers: dict):
        super().__init__(workers)
        self.waited = self.polled = 0

    def stats(self):
        self.waited += 1
        return super().stats()

    def poll_stats(self):
        self.polled += 1
        return super().stats()


def test_while_labels_flow_the_service_reads_the_workers_figures_without_waiting(monkeypatch):
    """The service's own loop reads the pool's figures by the way that does not wait, and waits for them only
    once drained (a read that waits for each worker in turn, behind its labels, takes a minute for 64 workers of
    1 s calls)."""
    import labeler.service as service_module

    monkeypatch.setattr(service_module, "CALLS_EVERY_S", 0.0)
    keys = Keys("svc-poll")
    worker = SlowEcho(0.02)
    backend = PolledBackend({"w0": worker})
    got: list[LabelledBatch] = []
    with Network() as net:
        bus = net.bus(keys, role="labeler", process="lab-t")
        report = m.Reporter(bus, interval_s=3600)
        service = LabelService(bus, Dispatcher(backend), report)
        service.start()
        thread = _run(service, {})
        _, peer, pub = _learner_and_actor(net, keys, got, thread)
        for seq in range(3):
            peer.put(pub, _states(seq))
        wait_until(lambda: len(got) == 3, "three batches labelled")
        assert backend.waited == 0 and backend.polled >= 1
        service.stopping.set()
        thread.join(timeout=20)
    assert backend.waited == 1  # the last figures, drained
    assert report.counters[m.CALL_S] == pytest.approx(worker.call_s)
