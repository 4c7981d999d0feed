"""State batches sent before the labeller service has subscribed are recovered, not written off (issue 19).

Another subscriber on the states (a recorder, a monitor) lets the actor's publisher match before the labeller
service is up: until now, what the actor sent in that moment was lost in transit, and the actor wrote it off
after ``label_timeout_s``, so those states were never learned from. The actor's publishers keep their last
batches and the labeller's subscriber fetches them when it joins; every state sent is labelled once. Over Zenoh
(its advanced publisher and subscriber) and over the in-process bus, which keeps the same promise.
"""
from __future__ import annotations

import dataclasses
import threading

import pytest

from actors.sim.presets import preset
from actors.sim.rig import SimRig
from actors.rig_actor import ActorConfig, PolicySlot, RigActor, initial_policy
from common import layout as layouts, wire
from common.wire import metrics as m
from common.wire.keys import Keys
from common.wire.messages import StateBatch
from labeler.dispatch import Dispatcher, LocalBackend
from labeler.service import LabelService
from tests.buses import KINDS, Network
from tests.labeler.test_service import Echo
from tests.waiting import wait_until


@pytest.mark.parametrize("kind", KINDS)
def test_batches_sent_before_the_labeller_subscribed_are_labelled_not_written_off(kind):
    keys = Keys("lost")
    board = layouts.load("test")
    rig_cfg = dataclasses.replace(preset("real"), timeout_s=2.0)  # 110 steps: 14 batches
    with Network(kind) as net:
        bystander = net.bus(keys, role="monitor", process="bystander")
        bystander.subscribe(keys.all_states, wire.Decoder(StateBatch), lambda batch: None)
        actor_bus = net.bus(keys, role="actor", process="rig-t")
        policy = initial_policy(board.name, half_extent=board.half_extent, tilt_max=rig_cfg.model.tilt_max, seed=0)
        report = m.Reporter(actor_bus, interval_s=3600)
        actor = RigActor(actor_bus, SimRig(board, rig_cfg), PolicySlot(policy, board=board.name, layout=board),
                         ActorConfig(batch=8, max_outstanding=32, label_timeout_s=15.0, drain_timeout_s=30.0),
                         report, run=keys.run, name="rig-t")
        actor.start()
        done = threading.Thread(target=actor.run, kwargs={"max_episodes": 1}, daemon=True)
        done.start()
        # two batches or more out, only the bystander there
        wait_until(lambda: report.counters.get(m.STATES_SENT, 0) >= 16, "the actor to send two batches", timeout_s=10)
        labeller_bus = net.bus(keys, role="labeler", process="lab-t")
        service = LabelService(labeller_bus, Dispatcher(LocalBackend({"w0": Echo()})), m.Reporter(labeller_bus, interval_s=3600))
        service.start()
        pump = threading.Thread(target=service.run, daemon=True)
        pump.start()
        done.join(timeout=60)
        assert not done.is_alive(), "the actor did not finish its episode"
        service.stopping.set()
        pump.join(timeout=20)
    sent = report.counters[m.STATES_SENT]
    assert report.counters.get(m.EXPIRED, 0) == 0, f"{report.counters.get(m.EXPIRED)} of {sent} states written off"
    assert report.counters[m.LABELS_RECEIVED] == sent
    assert service.report.counters[m.STATES_RECEIVED] == sent
    assert service.report.gauges.get(m.GAPS, 0) == 0
