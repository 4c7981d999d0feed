"""A fleet of rigs in one actor (issue 33): each rig is a rig of its own on the wire, and while one waits for its
expert's label the others drive on, so a pool of labellers sees as many states at once as there are rigs."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from actors.rig_actor import ActorConfig, PolicySlot, RigActor, initial_policy, lane_name
from actors.sim.config import RigConfig
from actors.sim.rig import SimRig
from common.wire import metrics as m
from common import wire
from common.files.dataset import episode_id
from common.wire.keys import Keys
from common.wire.messages import STOP, Control, LabelledBatch, StateBatch
from tests.buses import Network
from tests.waiting import wait_until


class Pool:
    """A labeller pool of ``workers`` that each answer one batch after ``delay_s``; records how many batches were
    waiting for an answer at once."""

    def __init__(self, net, keys, *, workers: int, delay_s: float):
        self.bus = net.bus(keys, role="labeler", process="pool")
        self.keys, self.delay_s = keys, delay_s
        self.batches: list[StateBatch] = []
        self.in_flight = self.most_in_flight = 0
        self._lock = threading.Lock()
        self._slots = threading.Semaphore(workers)
        self._publishers: dict[str, object] = {}
        self.bus.subscribe(keys.all_states, wire.Decoder(StateBatch), self._on_states)

    def _on_states(self, batch: StateBatch) -> None:
        with self._lock:
            self.batches.append(batch)
            self.in_flight += 1
            self.most_in_flight = max(self.most_in_flight, self.in_flight)
            if batch.rig not in self._publishers:
                self._publishers[batch.rig] = self.bus.publisher(self.keys.labels(batch.rig))
        threading.Thread(target=self._answer, args=(batch,), daemon=True).start()

    def _answer(self, batch: StateBatch) -> None:
        with self._slots:
            time.sleep(self.delay_s)  # the behaviour under test: an expert this slow
        n = len(batch.states)
        with self._lock:
            self.in_flight -= 1
            publisher = self._publishers[batch.rig]
        self.bus.put(publisher, LabelledBatch(
            rig=batch.rig, seq=batch.seq, episode=batch.episode, worker="w0", teacher="mpc@0123456789", state_ids=batch.state_ids,
            steps=batch.steps, waypoints=batch.waypoints, states=batch.states, commands=np.full((n, 2), 0.1, np.float32),
            solvers=("nmpc",) * n, statuses=("ok",) * n, solve_ms=np.full(n, self.delay_s * 1e3, np.float32),
            warm=np.ones(n, bool), policy_version=batch.policy_version, sent=batch.time, time=time.time(),
            urgent=batch.urgent))


def _fleet(net, keys, board, rigs: int, config: ActorConfig, *, timeout_s: float = 0.6) -> tuple[RigActor, m.Reporter]:
    rig_config = RigConfig(timeout_s=timeout_s)
    policy = initial_policy(board.name, half_extent=board.half_extent, tilt_max=rig_config.model.tilt_max, seed=0)
    bus = net.bus(keys, role="actor", process="fleet-t")
    report = m.Reporter(bus, interval_s=3600)
    actor = RigActor(bus, [SimRig(board, rig_config) for _ in range(rigs)],
                     PolicySlot(policy, board=board.name, inference="numpy"), config, report, run=keys.run, name="rig")
    actor.start()
    return actor, report


def test_each_rig_of_a_fleet_has_its_own_name_numbers_episodes_and_beta_turns(test_board):
    keys = Keys("fleet")
    with Network() as net:
        pool = Pool(net, keys, workers=4, delay_s=0.002)
        actor, report = _fleet(net, keys, test_board, 3, ActorConfig(beta=0.5, label_every=2, batch=4))
        totals = actor.run(max_episodes=2)
    names = [lane.name for lane in actor.lanes]
    assert names == ["rig-0", "rig-1", "rig-2"]
    by_rig = {name: [b for b in pool.batches if b.rig == name] for name in names}
    for name, batches in by_rig.items():
        assert sorted(b.seq for b in batches) == list(range(len(batches))), f"{name}'s batch numbers"
        ids = np.sort(np.concatenate([b.state_ids for b in batches]))
        np.testing.assert_array_equal(ids, np.arange(len(ids)))  # each rig numbers its states from 0
        assert totals[m.rig_metric(name, "batches_sent")] == len(batches)
        assert len({b.episode for b in batches}) == 2  # its two episodes
    episodes = [{b.episode for b in batches} for batches in by_rig.values()]
    assert not set.intersection(*episodes) and not (episodes[0] & episodes[1])  # no episode shared by two rigs
    assert {b.episode for b in by_rig["rig-1"]} == {episode_id(keys.run, 10_000), episode_id(keys.run, 10_001)}
    urgent = [[b.urgent for b in sorted(batches, key=lambda b: b.seq)] for batches in by_rig.values()]
    assert urgent[0] != urgent[1] != urgent[2]  # each rig draws its own expert's turns
    assert totals[m.STATES_SENT] == sum(len(b.states) for b in pool.batches) == totals[m.LABELS_RECEIVED]
    assert totals[m.EPISODES] == 6


def test_while_one_rig_waits_for_its_expert_the_others_drive_on(test_board):
    """beta 1: every streamed state is an expert's turn, which a rig waits for. A fleet of one keeps one state in
    flight; a fleet of four keeps the four workers of the pool busy at once, and so labels about four times as
    fast (a ratio in one run: the machine's speed cancels)."""
    rates = {}
    for rigs in (1, 4):
        keys = Keys(f"fleet-wait-{rigs}")
        with Network() as net:
            pool = Pool(net, keys, workers=4, delay_s=0.03)
            actor, report = _fleet(net, keys, test_board, rigs, ActorConfig(beta=1.0, label_every=2), timeout_s=60.0)
            thread = threading.Thread(target=actor.run, daemon=True)
            thread.start()
            wait_until(lambda: len(pool.batches) >= 60, "60 expert's turns", timeout_s=120, every_s=0.05)
            t0, n0 = time.monotonic(), len(pool.batches)
            wait_until(lambda: len(pool.batches) >= n0 + 60, "60 more", timeout_s=120, every_s=0.05)
            rates[rigs] = (len(pool.batches) - n0) / (time.monotonic() - t0)
            most = pool.most_in_flight
            actor.stop(hurry=True)
            thread.join(timeout=30)
            assert not thread.is_alive()
        assert most == rigs, f"{rigs} rigs kept {most} states in flight at most"
        assert report.counters[m.LABEL_WAIT_S] > 0
    assert rates[4] > 2.5 * rates[1], rates


def test_a_fleet_takes_new_weights_between_steps_of_every_rig(test_board):
    from tests.actors.test_rig_actor import _weights

    keys = Keys("fleet-swap")
    with Network() as net:
        Pool(net, keys, workers=2, delay_s=0.001)
        actor, report = _fleet(net, keys, test_board, 3, ActorConfig(), timeout_s=60.0)
        source = net.bus(keys, role="learner", process="src")
        pub = source.publisher(keys.weights)
        other = initial_policy(test_board.name, half_extent=test_board.half_extent, tilt_max=np.radians([9, 6]), seed=5)
        thread = threading.Thread(target=actor.run, daemon=True)
        thread.start()
        source.put(pub, _weights(other, 1))
        wait_until(lambda: actor.versions[-1] == 1, "v1 swapped in")
        sent = {b: report.counters.get(m.rig_metric(b, "states_visited"), 0) for b in ("rig-0", "rig-1", "rig-2")}
        wait_until(lambda: all(report.counters.get(m.rig_metric(b, "states_visited"), 0) > sent[b] + 5 for b in sent),
                   "every rig driving on v1")
        source.put(source.publisher(keys.control), Control(command=STOP, role="*", time=time.time()))
        thread.join(timeout=30)
    assert actor.versions == [0, 1] and report.counters[m.SWAPS] == 1  # one swap serves the whole fleet


def test_lane_names():
    assert lane_name("rig-0", 0, 1, 0) == "rig-0" and lane_name("rig-0", 0, 1, 2) == "rig-0.2"
    assert lane_name("rig", 3, 8, 0) == "rig-3" and lane_name("rig", 3, 8, 1) == "rig-3.1"


def test_a_physical_rig_is_a_fleet_of_one(test_board):
    class Paced(SimRig):
        paced = True

    with Network() as net:
        bus = net.bus(Keys("fleet-ros"), role="actor", process="a")
        policy = initial_policy(test_board.name, half_extent=test_board.half_extent, tilt_max=np.radians([9, 6]), seed=0)
        with pytest.raises(ValueError, match="a physical rig is a fleet of one"):
            RigActor(bus, [Paced(test_board), SimRig(test_board)], PolicySlot(policy, board=test_board.name, inference="numpy"),
                     ActorConfig(), m.Reporter(bus, interval_s=3600), run="r", name="rig")


def test_a_fleets_first_episodes_start_spread_along_the_path_and_later_ones_at_the_start(test_board):
    """Rig k of K starts its first episode k/K along the path, so that the fleet's first labels cover the board as
    one rig's first episode does; every later episode starts at the start, as the method's."""
    from common.geometry import BoardGeometry

    keys = Keys("fleet-spread")
    with Network() as net:
        pool = Pool(net, keys, workers=4, delay_s=0.001)
        actor, report = _fleet(net, keys, test_board, 4, ActorConfig(batch=4), timeout_s=0.3)
        actor.run(max_episodes=2)
    geometry = BoardGeometry(test_board)
    for k in range(4):
        batches = sorted((b for b in pool.batches if b.rig == f"rig-{k}"), key=lambda b: b.seq)
        first, second = batches[0], next(b for b in batches if b.episode != batches[0].episode)
        expected = geometry.point_at(np.array([geometry.length * k / 4]))[0]
        assert np.linalg.norm(first.states[0, :2] - expected) < 0.01, f"rig-{k} began its first episode elsewhere"
        assert np.linalg.norm(second.states[0, :2] - test_board.start) < 0.01, f"rig-{k} began its second off the start"
    assert {int(b.waypoints[0]) for b in pool.batches if b.rig == "rig-3" and b.seq == 0} != {0}
