"""The dispatcher: sticky by episode, bounded per worker, urgent first, nothing lost when a worker dies."""
from __future__ import annotations

import itertools
import time

import numpy as np
import pytest

from common import wire
from common.wire.messages import StateBatch
from labeler.dispatch import Dispatcher, NoWorkersError, WorkerLost


class FakeBackend:
    """Workers whose calls finish (or die) when the test says so."""

    def __init__(self, names):
        self.names = list(names)
        self.calls: dict[int, tuple[str, bytes]] = {}
        self.outcome: dict[int, object] = {}
        self.ids = itertools.count()
        self.submitted: list[tuple[str, int]] = []

    def workers(self):
        return self.names

    def submit(self, worker, payload):
        handle = next(self.ids)
        self.calls[handle] = (worker, payload)
        self.submitted.append((worker, wire.Decoder(StateBatch).decode(payload).seq))
        return handle

    def finish(self, worker=None, lost=False):
        for handle, (w, payload) in self.calls.items():
            if handle not in self.outcome and (worker is None or w == worker):
                self.outcome[handle] = WorkerLost("died") if lost else payload

    def wait(self, handles, timeout):
        done = [(h, self.outcome.pop(h)) for h in handles if h in self.outcome]
        for h, _ in done:
            del self.calls[h]
        return done


def batch(seq, episode=1, rig="rig-0", urgent=False):
    b = StateBatch(rig=rig, seq=seq, state_ids=np.arange(seq * 2, seq * 2 + 2), episode=episode,
                   steps=np.arange(2, dtype=np.int32), waypoints=np.zeros(2, np.int32), states=np.zeros((2, 6), np.float32),
                   policy_version=0, time=time.time(), urgent=urgent)
    return b, wire.encode(b)


def test_an_episode_sticks_to_one_worker_and_new_episodes_go_to_the_least_loaded():
    backend = FakeBackend(["w0", "w1"])
    d = Dispatcher(backend, max_in_flight=8)
    for seq in range(3):
        d.add(*batch(seq, episode=1))
    d.add(*batch(3, episode=2, rig="rig-1"))
    d.pump(0)
    workers = dict(backend.submitted)
    by_worker = {w: [s for ww, s in backend.submitted if ww == w] for w in workers}
    assert by_worker == {"w0": [0, 1, 2], "w1": [3]}


def test_a_new_episode_goes_to_the_worker_with_the_fewest_episodes_not_the_emptiest_queue():
    """Two rigs on w0, both between two states (nothing in flight), one on w1 with a state in flight: a new rig's
    episode goes to w1, which has fewer rigs to serve, though w0 is idle at that moment."""
    backend = FakeBackend(["w0", "w1"])
    d = Dispatcher(backend, max_in_flight=2)
    for seq, rig in enumerate(["rig-0", "rig-1", "rig-2"]):
        d.add(*batch(seq, rig=rig))
        d.pump(0)
    assert dict((s, w) for w, s in backend.submitted) == {0: "w0", 1: "w1", 2: "w0"}
    backend.finish("w0")
    assert len(d.pump(0)) == 2  # rig-0's and rig-2's labels are back: w0 holds nothing now, w1 one state
    d.add(*batch(3, rig="rig-3"))
    d.add(*batch(4, rig="rig-0", episode=2))  # rig-0's next episode: its old one no longer counts for w0
    d.pump(0)
    assert sorted(backend.submitted[3:]) == [("w0", 4), ("w1", 3)]


def test_calls_in_flight_per_worker_are_bounded_and_the_rest_waits():
    backend = FakeBackend(["w0"])
    d = Dispatcher(backend, max_in_flight=2)
    for seq in range(5):
        d.add(*batch(seq))
    d.pump(0)
    assert len(backend.calls) == 2 and d.queued == 3 and d.pending_states == 10
    backend.finish()
    done = d.pump(0)
    assert [j.batch.seq for j, _ in done] == [0, 1]
    assert len(backend.calls) == 2 and d.queued == 1


def test_an_urgent_batch_jumps_the_queue_of_its_worker():
    backend = FakeBackend(["w0"])
    d = Dispatcher(backend, max_in_flight=1)
    for seq in range(3):
        d.add(*batch(seq))
    d.pump(0)
    d.add(*batch(3, urgent=True))
    backend.finish()
    d.pump(0)
    assert [s for _, s in backend.submitted] == [0, 3]


def test_calls_of_a_dead_worker_are_submitted_again_and_returned_once():
    backend = FakeBackend(["w0", "w1"])
    d = Dispatcher(backend, max_in_flight=2)
    for seq in range(4):
        d.add(*batch(seq))
    d.pump(0)
    backend.finish(lost=True)  # the worker died with both calls in flight
    assert d.pump(0) == []
    assert d.resubmitted == 2
    results = []
    for _ in range(4):
        backend.finish()
        results += [j.batch.seq for j, _ in d.pump(0)]
    assert sorted(results) == [0, 1, 2, 3]  # all four, each once
    assert [w for w, _ in backend.submitted] == ["w0"] * 6  # the restarted worker keeps its episode


def test_a_worker_that_keeps_dying_is_given_up_and_its_queue_moves():
    backend = FakeBackend(["w0", "w1"])
    d = Dispatcher(backend, max_in_flight=1, give_up_after=3)
    d.add(*batch(0, episode=1))
    d.add(*batch(1, episode=1))
    for _ in range(3):
        d.pump(0)
        backend.finish("w0", lost=True)
    d.pump(0)
    assert d.live_workers == 1
    backend.finish("w1")
    done = d.pump(0)
    backend.finish("w1")
    done += d.pump(0)
    assert sorted(j.batch.seq for j, _ in done) == [0, 1]
    for _ in range(2):
        backend.finish("w1", lost=True)
        d.pump(0)
    with pytest.raises(NoWorkersError, match="every worker was given up"):
        for _ in range(3):
            d.add(*batch(5, episode=9))
            d.pump(0)
            backend.finish("w1", lost=True)
            d.pump(0)


def test_a_late_result_of_a_given_up_worker_is_dropped_not_returned_twice():
    backend = FakeBackend(["w0", "w1"])
    d = Dispatcher(backend, max_in_flight=2, give_up_after=1)
    d.add(*batch(0, episode=1))
    d.add(*batch(1, episode=1))
    d.pump(0)  # both calls in flight on w0
    first, second = sorted(backend.calls)
    backend.outcome[first] = WorkerLost("node gone")  # w0 is given up at once; its other call still comes back
    backend.outcome[second] = backend.calls[second][1]
    assert d.pump(0) == [] and d.live_workers == 1
    done = []
    for _ in range(3):
        backend.finish("w1")
        done += [j.batch.seq for j, _ in d.pump(0)]
    assert sorted(done) == [0, 1]  # each once, from w1


def test_a_lost_call_waits_for_the_backoff_before_it_is_submitted_again():
    now = [0.0]
    backend = FakeBackend(["w0"])
    d = Dispatcher(backend, max_in_flight=1, retry_backoff_s=1.0, clock=lambda: now[0])
    d.add(*batch(0))
    d.pump(0)
    backend.finish(lost=True)
    d.pump(0)
    assert len(backend.submitted) == 1 and d.queued == 1  # not yet: the worker may be restarting
    now[0] = 0.9
    d.pump(0)
    assert len(backend.submitted) == 1
    now[0] = 1.0
    d.pump(0)
    assert len(backend.submitted) == 2
    backend.finish(lost=True)
    d.pump(0)
    now[0] = 2.5  # the second loss in a row doubles the wait (to 2 s)
    d.pump(0)
    assert len(backend.submitted) == 2
    now[0] = 3.0
    d.pump(0)
    assert len(backend.submitted) == 3


class ManyBackend(FakeBackend):
    """A backend that also takes several batches in one call."""

    def submit_many(self, worker, payloads):
        handle = next(self.ids)
        self.calls[handle] = (worker, list(payloads))
        for payload in payloads:
            self.submitted.append((worker, wire.Decoder(StateBatch).decode(payload).seq))
        return handle


def test_batches_waiting_beyond_a_workers_free_calls_go_together_and_come_back_each_once():
    backend = ManyBackend(["w0"])
    d = Dispatcher(backend, max_in_flight=2, coalesce_states=6)
    for seq in range(7):  # 2 states each
        d.add(*batch(seq))
    d.pump(0)
    calls = [payload for _, payload in backend.calls.values()]
    assert [len(c) if isinstance(c, list) else 1 for c in calls] == [3, 3]  # two calls of three batches each
    assert d.queued == 1
    backend.finish()
    done = d.pump(0)
    assert [j.batch.seq for j, _ in done] == [0, 1, 2, 3, 4, 5]
    assert all(wire.Decoder(StateBatch).decode(p).seq == j.batch.seq for j, p in done)  # each its own labels
    assert len(backend.calls) == 1 and d.queued == 0  # the last one alone: nothing waits behind it


def test_a_lost_coalesced_call_is_one_loss_and_its_batches_go_back_in_order():
    backend = ManyBackend(["w0"])
    d = Dispatcher(backend, max_in_flight=1, coalesce_states=8, give_up_after=2)
    for seq in range(5):
        d.add(*batch(seq))
    d.pump(0)
    backend.finish(lost=True)
    assert d.pump(0) == [] and d.resubmitted == 4
    assert d.live_workers == 1  # one lost call, not four
    backend.finish()
    done = d.pump(0)
    backend.finish()
    done += d.pump(0)
    assert [j.batch.seq for j, _ in done] == [0, 1, 2, 3, 4]


def test_a_single_batch_goes_alone_when_a_call_is_free():
    backend = ManyBackend(["w0"])
    d = Dispatcher(backend, max_in_flight=2, coalesce_states=16)
    d.add(*batch(0))
    d.add(*batch(1))
    d.pump(0)
    assert [p for _, p in backend.calls.values() if isinstance(p, list)] == []  # two free calls: one batch each


def test_the_calls_a_worker_held_when_it_died_count_as_one_loss():
    """Both calls in flight fail with the worker: one loss (one backoff), so that the worker is given up after
    give_up_after deaths in a row, not after half as many."""
    now = [0.0]
    backend = FakeBackend(["w0", "w1"])
    d = Dispatcher(backend, max_in_flight=2, give_up_after=2, retry_backoff_s=1.0, clock=lambda: now[0])
    d.add(*batch(0, episode=1))
    d.add(*batch(1, episode=1))
    d.pump(0)
    assert [w for w, _ in backend.submitted] == ["w0", "w0"]
    backend.finish("w0", lost=True)
    backend.finish("w0", lost=True)
    d.pump(0)
    assert d.live_workers == 2 and d.workers["w0"].losses == 1 and d.resubmitted == 2
    now[0] = 1.0  # after the backoff: both submitted again, and lost again (the second death in a row)
    d.pump(0)
    assert [w for w, _ in backend.submitted[2:]] == ["w0", "w0"]
    backend.finish("w0", lost=True)
    backend.finish("w0", lost=True)
    d.pump(0)
    assert d.live_workers == 1 and d.workers["w0"].dead
    done = []
    for _ in range(3):
        backend.finish("w1")
        done += [j.batch.seq for j, _ in d.pump(0)]
    assert sorted(done) == [0, 1]  # moved to w1, each once


def test_occupied_seconds_count_the_time_a_worker_has_a_call_in_flight_not_the_time_it_waits_for_states():
    """A worker with two calls in flight is occupied once (not twice), from its first submission to its last result;
    the seconds it waits with nothing in flight are not counted, and a span still open counts up to now."""
    now = [0.0]
    backend = FakeBackend(["w0", "w1"])
    d = Dispatcher(backend, max_in_flight=2, retry_backoff_s=1.0, clock=lambda: now[0])
    d.pump(0)
    now[0] = 5.0  # nothing to do for 5 s: not occupied
    assert d.occupied_s == 0.0
    d.add(*batch(0))
    d.pump(0)  # on w0 from 5
    now[0] = 5.5
    d.add(*batch(1))
    d.pump(0)  # the same episode's next batch: w0's second call in flight
    now[0] = 6.0
    first = min(backend.calls)
    backend.outcome[first] = backend.calls[first][1]
    d.pump(0)  # the first call back at 6: the second still occupies w0
    now[0] = 7.0
    backend.finish()
    d.pump(0)
    assert d.occupied_s == pytest.approx(2.0)  # 5 to 7, once, though two calls overlapped
    now[0] = 10.0
    d.add(*batch(0, episode=2, rig="rig-1"))
    d.pump(0)  # w1 (fewest episodes) starts a span at 10
    now[0] = 10.5
    assert d.occupied_s == pytest.approx(2.5)  # the open span counts up to now
    backend.finish(lost=True)
    d.pump(0)  # a lost call closes the span too; the batch waits out the backoff in the queue, occupying nothing
    now[0] = 11.0
    assert d.occupied_s == pytest.approx(2.5)
    d.pump(0)  # submitted again at 11.5 at the earliest: still waiting
    now[0] = 12.0
    d.pump(0)  # submitted again: a new span from 12
    now[0] = 13.0
    assert d.occupied_s == pytest.approx(3.5)
