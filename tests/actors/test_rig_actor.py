"""The rig actor on the in-process bus (the flow test over Zenoh as well) against a scripted labeller.

The scripted labeller answers every state batch with a LabelledBatch after a
delay the test chooses, so flow control, drops, the expert's turns and weight
swaps can be checked exactly.
"""
from __future__ import annotations

import hashlib
import threading
import time

import numpy as np
import pytest

from actors.sim.rig import SimRig
from actors.rig_actor import ActorConfig, PolicySlot, RigActor, initial_policy
from actors.sim.config import RigConfig
from common.wire import metrics as m
from common.files import modelfile
from common import wire
from common.wire.keys import Keys
from common.wire.messages import STOP, Control, LabelledBatch, StateBatch, Weights
from tests.buses import KINDS, Network
from tests.waiting import wait_until


@pytest.fixture
def net(request):
    """The buses' network: in-process unless a test asks for ``zenoh`` (``indirect`` parametrisation)."""
    with Network(getattr(request, "param", "loopback")) as network:
        yield network


class ScriptedLabeller:
    """Answers state batches with fixed commands after ``delay_s``; records what it saw.

    The batches numbered below ``first`` are answered after ``first_delay_s`` instead (None: never), as if lost
    in transit.
    """

    def __init__(self, net, keys, *, delay_s=0.0, command=(0.3, -0.2), first=0, first_delay_s=None):
        self.bus = net.bus(keys, role="labeler", process="scripted")
        self.delay_s, self.command = delay_s, np.asarray(command, np.float32)
        self.first, self.first_delay_s = first, first_delay_s
        self.batches: list[StateBatch] = []
        self.max_pending = 0
        self._pending = 0
        self._lock = threading.Lock()
        self._pub = self.bus.publisher(keys.labels("rig-t"))
        self.bus.subscribe(keys.all_states, wire.Decoder(StateBatch), self._on_states)

    def _on_states(self, batch: StateBatch) -> None:
        with self._lock:
            self.batches.append(batch)
        delay = self.delay_s if batch.seq >= self.first else self.first_delay_s
        if delay is not None:
            threading.Thread(target=self._answer, args=(batch, delay), daemon=True).start()

    def _answer(self, batch: StateBatch, delay_s: float) -> None:
        time.sleep(delay_s)  # the behaviour under test: a labeller this slow to answer
        n = len(batch.states)
        self.bus.put(self._pub, LabelledBatch(
            rig=batch.rig, seq=batch.seq, episode=batch.episode, worker="w0", teacher="mpc@0123456789", state_ids=batch.state_ids,
            steps=batch.steps, waypoints=batch.waypoints, states=batch.states, commands=np.tile(self.command, (n, 1)),
            solvers=("nmpc",) * n, statuses=("ok",) * n, solve_ms=np.ones(n, np.float32), warm=np.ones(n, bool),
            policy_version=batch.policy_version, sent=batch.time, time=time.time(), urgent=batch.urgent))

    def close(self):
        self.bus.close()


def _run_bounded(actor, within_s=30.0, **run):
    """``actor.run(**run)``, failing (not hanging) if it has not returned ``within_s``."""
    result = {}
    thread = threading.Thread(target=lambda: result.update(actor.run(**run)), daemon=True)
    thread.start()
    thread.join(within_s)
    stalled = thread.is_alive()
    if stalled:
        actor.stopping.set()
        thread.join(10)
    assert not stalled, f"the actor stalled: {actor.outstanding} states outstanding"
    return result


def _actor(net, keys, test_board, config, *, timeout_s=3.0):
    rig = SimRig(test_board, RigConfig(timeout_s=timeout_s))
    policy = initial_policy(test_board.name, half_extent=test_board.half_extent, tilt_max=rig.config.model.tilt_max, seed=0)
    bus = net.bus(keys, role="actor", process="rig-t")
    report = m.Reporter(bus, interval_s=3600)
    slot = PolicySlot(policy, board=test_board.name, inference="numpy")
    actor = RigActor(bus, rig, slot, config, report, run=keys.run, name="rig-t")
    actor.start()
    return actor, bus, report


@pytest.mark.parametrize("net", KINDS, indirect=True)
def test_on_the_sim_the_actor_waits_for_labels_and_never_exceeds_the_bound(net, test_board):
    keys = Keys("flow")
    labeller = ScriptedLabeller(net, keys, delay_s=0.02)
    actor, bus, report = _actor(net, keys, test_board, ActorConfig(batch=4, max_outstanding=12))
    outstanding = []
    original = actor._send

    def watched(lane, rows, episode, *, urgent):
        seq = original(lane, rows, episode, urgent=urgent)
        outstanding.append(actor.outstanding)
        return seq

    actor._send = watched
    try:
        totals = actor.run(max_episodes=1)
    finally:
        bus.close()
        labeller.close()
    assert max(outstanding) <= 12
    assert totals.get(m.DROPPED, 0) == 0
    assert totals[m.STATES_VISITED] == totals[m.STATES_SENT] == totals[m.LABELS_RECEIVED]
    ids = np.concatenate([b.state_ids for b in labeller.batches])
    np.testing.assert_array_equal(ids, np.arange(len(ids)))  # every state once, in order
    assert [b.seq for b in labeller.batches] == list(range(len(labeller.batches)))
    assert all(len(set(b.steps)) == len(b.steps) for b in labeller.batches)


@pytest.mark.parametrize("late", [False, True], ids=["never-answered", "answered-late"])
def test_batches_whose_labels_do_not_come_back_are_written_off_and_the_actor_goes_on(net, test_board, late):
    keys = Keys(f"expire-{late}")
    labeller = ScriptedLabeller(net, keys, first=3, first_delay_s=5.0 if late else None)  # 12 states "lost"
    actor, bus, report = _actor(net, keys, test_board, ActorConfig(batch=4, max_outstanding=12, label_timeout_s=1.0),
                                timeout_s=1.0)
    try:
        totals = _run_bounded(actor, max_episodes=1)  # without the write-off it waits on the 12 for ever
        if late:
            wait_until(lambda: report.counters.get(m.LABELS_LATE, 0) >= 12, "the 12 late labels", timeout_s=15)
    finally:
        bus.close()
        labeller.close()
    assert totals[m.STATES_VISITED] == totals[m.STATES_SENT] == 55
    assert totals[m.EXPIRED] == 12
    assert totals[m.LABELS_RECEIVED] == 55 - 12
    assert actor.outstanding == 0
    assert report.counters.get(m.LABELS_LATE, 0) == (12 if late else 0)  # counted, not taken off twice


class LosesOnce(ScriptedLabeller):
    """Never sees the first ``times`` arrivals of batch 1 (as Zenoh's recovery can miss a batch sent just before a
    labeller subscribed, and a labeller that dies loses the batches it held), and takes each batch number once, as
    the labeller service does."""

    times = 1

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.seen: set[int] = set()
        self.missed = 0

    @property
    def lost(self) -> bool:
        return self.missed == self.times

    def _on_states(self, batch: StateBatch) -> None:
        if batch.seq == 1 and self.missed < self.times:
            self.missed += 1
            return
        if batch.seq not in self.seen:
            self.seen.add(batch.seq)
            super()._on_states(batch)


class LosesThrice(LosesOnce):
    times = 3


@pytest.mark.parametrize("labeller_kind", [LosesOnce, LosesThrice])
def test_a_batch_lost_in_transit_is_sent_again_and_labelled_not_written_off(net, test_board, labeller_kind):
    keys = Keys("resend")
    labeller = labeller_kind(net, keys)
    actor, bus, report = _actor(net, keys, test_board, ActorConfig(batch=4, max_outstanding=12, label_timeout_s=10.0,
                                                                       resend_after_s=0.3), timeout_s=1.0)
    try:
        totals = _run_bounded(actor, max_episodes=1)
    finally:
        bus.close()
        labeller.close()
    assert labeller.lost and totals.get(m.EXPIRED, 0) == 0
    assert totals[m.RESENT] >= labeller.times and totals[m.STATES_SENT] == totals[m.LABELS_RECEIVED] == 55  # sent again, not counted again
    ids = np.sort(np.concatenate([b.state_ids for b in labeller.batches]))
    np.testing.assert_array_equal(ids, np.arange(55))  # batch 1's states among them, each once


def test_at_stop_the_actor_writes_off_lost_batches_instead_of_waiting_the_whole_drain(net, test_board):
    keys = Keys("expire-drain")
    labeller = ScriptedLabeller(net, keys, first=10**9)  # nothing ever answered: every batch lost
    actor, bus, report = _actor(net, keys, test_board, ActorConfig(batch=4, max_outstanding=12, label_timeout_s=0.5,
                                                                       drain_timeout_s=60.0), timeout_s=1.0)
    try:
        totals = _run_bounded(actor, within_s=20.0, max_episodes=1)  # the drain alone would wait 60 s
    finally:
        bus.close()
        labeller.close()
    assert totals[m.STATES_SENT] == totals[m.EXPIRED] == 55
    assert actor.outstanding == 0 and totals.get(m.LABELS_RECEIVED, 0) == 0


def test_in_realtime_the_actor_holds_the_rate_and_drops_the_oldest_states(net, test_board):
    keys = Keys("realtime")
    labeller = ScriptedLabeller(net, keys, delay_s=0.5)  # far slower than the rig
    actor, bus, report = _actor(net, keys, test_board, ActorConfig(batch=4, max_outstanding=8, realtime=True),
                                timeout_s=1.0)
    try:
        t0 = time.monotonic()
        totals = actor.run(max_episodes=1)
        wall = time.monotonic() - t0
    finally:
        bus.close()
        labeller.close()
    steps = totals[m.STATES_VISITED]
    assert steps == 55  # one second at 55 Hz
    assert 0.9 < wall < 8.0  # the rate held (55 steps take a second), then the drain of what was sent
    assert totals[m.DROPPED] > 0
    assert totals[m.STATES_SENT] + totals[m.DROPPED] == steps
    assert totals[m.LABELS_RECEIVED] == totals[m.STATES_SENT]
    ids = np.concatenate([b.state_ids for b in labeller.batches])
    assert ids[0] == 0 and np.all(np.diff(ids) > 0)  # the dropped ones are gaps, never reordered


def _one_episode_executing(actor, bus, labeller):
    """One episode of ``actor``; its totals and every command the rig executed. Closes bus and labeller."""
    applied = []
    step = actor.rig.step
    actor.rig.step = lambda u, **kw: (applied.append(np.array(u)), step(u, **kw))[1]
    try:
        return actor.run(max_episodes=1), applied
    finally:
        bus.close()
        labeller.close()


def test_the_expert_drives_on_its_turns_and_late_answers_are_counted(net, test_board):
    keys = Keys("beta")
    labeller = ScriptedLabeller(net, keys, delay_s=0.0, command=(1.0, -1.0))
    actor, bus, report = _actor(net, keys, test_board, ActorConfig(batch=4, max_outstanding=12, beta=1.0, deadline_ms=500),
                                timeout_s=0.5)
    totals, applied = _one_episode_executing(actor, bus, labeller)
    assert totals[m.EXPERT_STEPS] == len(applied) > 20
    assert totals.get(m.EXPERT_LATE, 0) == 0
    np.testing.assert_allclose(applied, np.tile([1.0, -1.0], (len(applied), 1)))  # the expert's commands, executed
    assert all(b.urgent and len(b.states) == 1 for b in labeller.batches)

    keys = Keys("beta-late")
    slow = ScriptedLabeller(net, keys, delay_s=0.05, command=(1.0, -1.0))
    actor, bus, report = _actor(net, keys, test_board, ActorConfig(beta=1.0, deadline_ms=5), timeout_s=0.2)
    try:
        totals = actor.run(max_episodes=1)
    finally:
        bus.close()
        slow.close()
    assert totals[m.EXPERT_LATE] == totals[m.EXPERT_STEPS] > 5


def test_on_the_simulated_rig_an_expert_slower_than_a_period_still_drives_and_holds_between_streamed_steps(
        net, test_board):
    """No deadline given and not realtime: the actor waits for the expert, whose turn lasts to the next
    streamed step (with label_every 2, both steps get its command)."""
    keys = Keys("beta-slow-sim")
    slow = ScriptedLabeller(net, keys, delay_s=0.04, command=(1.0, -1.0))  # two periods late
    actor, bus, report = _actor(net, keys, test_board, ActorConfig(beta=1.0, label_every=2), timeout_s=0.4)
    totals, applied = _one_episode_executing(actor, bus, slow)
    assert actor.deadline_s == actor.config.label_timeout_s
    assert totals.get(m.EXPERT_LATE, 0) == 0 and totals[m.EXPERT_STEPS] >= len(applied) // 2 > 5
    np.testing.assert_allclose(applied, np.tile([1.0, -1.0], (len(applied), 1)))


def _weights(policy, version, *, sha=None):
    policy = modelfile.PolicyWeights(**{**policy.__dict__, "meta": modelfile.ModelMeta(
        board=policy.meta.board, dataset_size=version, policy_version=version)})
    data = modelfile.dumps(policy)
    return Weights(version=version, sha256=sha or hashlib.sha256(data).hexdigest(), model=data, board=policy.meta.board,
                   samples=version, time=time.time())


def test_new_weights_are_swapped_in_between_steps_and_bad_ones_refused(net, test_board):
    keys = Keys("swap")
    labeller = ScriptedLabeller(net, keys)
    actor, bus, report = _actor(net, keys, test_board, ActorConfig(label_timeout_s=2.0), timeout_s=60.0)
    source = net.bus(keys, role="learner", process="src")
    pub = source.publisher(keys.weights)
    other = initial_policy(test_board.name, half_extent=test_board.half_extent, tilt_max=np.radians([9, 6]), seed=5)
    thread = threading.Thread(target=actor.run, daemon=True)
    def until(condition, what):
        deadline = time.monotonic() + 20
        while not condition():
            assert time.monotonic() < deadline, (
                f"timed out waiting for {what}: versions {actor.versions}, offered up to v{actor.slot.latest_seen}, "
                f"{actor.outstanding} states outstanding, {len(labeller.batches)} batches at the labeller")
            time.sleep(0.01)

    try:
        source.wait_for_subscribers(pub)
        thread.start()
        # Over Zenoh this test had to repeat v1: messages sent in the first moments after the sessions opened were
        # sometimes lost. The in-process bus loses nothing, so each version is sent once.
        source.put(pub, _weights(other, 1))
        until(lambda: actor.versions[-1] == 1, "v1 to be swapped in")
        source.put(pub, _weights(other, 2, sha="0" * 64))  # corrupt: refused and counted
        until(lambda: report.counters.get(m.REJECTED, 0) >= 1, "the corrupt v2 to be refused")
        source.put(pub, _weights(other, 3))
        until(lambda: actor.versions[-1] == 3, "v3 to be swapped in")
        source.put(pub, _weights(other, 2))  # stale: older than what the actor drives
        source.put(pub, _weights(other, 4))
        until(lambda: actor.versions[-1] == 4, "v4 to be swapped in")
        source.put(source.publisher(keys.control), Control(command=STOP, role="*", time=time.time()))
        thread.join(timeout=30)
    finally:
        source.close()
        bus.close()
        labeller.close()
    assert actor.versions == [0, 1, 3, 4]
    assert report.snapshot()[m.REJECTED] >= 1
    assert actor.slot.current.policy.meta.policy_version == 4
