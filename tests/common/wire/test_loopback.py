"""The in-process bus (common.wire.loopback): Zenoh's key matching, the codec's rejections, a thread per bus, recovery
for late joiners, queries, and nothing delivered once closed; and both buses have the interface's methods."""
from __future__ import annotations

import inspect
import threading
import time

import numpy as np
import pytest

from common import wire
from common.wire.bus import HIGH, MessageBus, Publisher
from common.wire.keys import Keys
from common.wire.loopback import Loopback, LoopbackBus
from common.wire.messages import STOP, Control, Metrics, StateBatch
from common.wire.bus import RECOVER_SAMPLES
from common.wire.transport import Bus

WAIT_S = 5.0
KEYS = Keys("loop")


class Inbox:
    """Messages one subscription handled, and the threads it handled them on; waits without sleeping."""

    def __init__(self):
        self.messages: list = []
        self.threads: set[str] = set()
        self._changed = threading.Condition()

    def __call__(self, message, *payload) -> None:
        with self._changed:
            self.messages.append((message, *payload) if payload else message)
            self.threads.add(threading.current_thread().name)
            self._changed.notify_all()

    def wait(self, n: int) -> list:
        with self._changed:
            assert self._changed.wait_for(lambda: len(self.messages) >= n, WAIT_S), f"{len(self.messages)} of {n}"
            return list(self.messages)


def control(role: str = "*") -> Control:
    return Control(command=STOP, role=role, time=1.0)


def states(seq: int, rig: str = "rig-0") -> StateBatch:
    return StateBatch(rig=rig, seq=seq, state_ids=np.arange(2), episode=1, steps=np.arange(2, dtype=np.int32),
                      waypoints=np.zeros(2, np.int32), states=np.zeros((2, 6), np.float32), policy_version=0,
                      time=1.0, urgent=False)


@pytest.fixture
def net():
    return Loopback()


@pytest.fixture
def buses(net):
    opened: list[LoopbackBus] = []

    def open_bus(process: str, role: str = "test") -> LoopbackBus:
        opened.append(net.bus(KEYS, role=role, process=process))
        return opened[-1]

    yield open_bus
    for bus in opened:
        bus.close()


@pytest.mark.parametrize("implementation", [LoopbackBus, Bus])
def test_both_buses_have_every_method_of_the_interface_with_its_parameters(implementation):
    for name, member in vars(MessageBus).items():
        if name.startswith("_") or not (inspect.isfunction(member) or isinstance(member, property)):
            continue
        ours = inspect.getattr_static(implementation, name)
        if isinstance(member, property):
            assert isinstance(ours, property), f"{implementation.__name__}.{name} is not a property"
            continue
        want = list(inspect.signature(member).parameters)
        got = list(inspect.signature(getattr(implementation, name)).parameters)
        if isinstance(ours, staticmethod):
            want = want[1:]
        assert got == want, f"{implementation.__name__}.{name}{got} differs from MessageBus.{name}{want}"


def test_a_loopback_bus_and_its_publisher_are_the_interfaces(buses):
    bus = buses("a")
    assert isinstance(bus, MessageBus)
    assert isinstance(bus.publisher(KEYS.control), Publisher)


def test_keys_match_as_zenoh_matches_them_one_chunk_for_star_any_for_double_star(buses):
    sender, receiver = buses("sender"), buses("receiver")
    one, many = Inbox(), Inbox()
    receiver.subscribe(f"{KEYS.prefix}/states/*", wire.Decoder(StateBatch), one)
    receiver.subscribe(KEYS.all_metrics, wire.Decoder(Metrics), many)
    for key in (KEYS.labels("rig-0"), f"{KEYS.states('rig-0')}/deeper", Keys("other").states("rig-0"),
                KEYS.states("rig-1")):
        sender.put(sender.publisher(key), states(0, rig="rig-1" if key == KEYS.states("rig-1") else "rig-0"))
    for process in ("a", "b"):
        sender.put(sender.publisher(KEYS.metrics("actor", process)),
                   Metrics(role="actor", process=process, lineage=process, time=1.0, values={}, final=False))
    assert [m.process for m in many.wait(2)] == ["a", "b"]
    # One thread delivers in the order published: the states went before the metrics, so all of them are in.
    assert [b.rig for b in one.messages] == ["rig-1"]  # the one key of the four that matches states/*


def test_a_publisher_matches_while_a_subscription_intersects_its_key(buses):
    sender, receiver = buses("sender"), buses("receiver")
    publisher = sender.publisher(KEYS.states("rig-0"))
    other = sender.publisher(KEYS.labels("rig-0"))
    assert not publisher.matching_status.matching
    assert not sender.wait_for_subscribers(publisher, give_up=lambda: True)
    receiver.subscribe(KEYS.all_states, wire.Decoder(StateBatch), Inbox())
    assert publisher.matching_status.matching and not other.matching_status.matching
    assert sender.wait_for_subscribers(publisher)
    receiver.close()
    assert not publisher.matching_status.matching


def test_payloads_go_through_the_codec_so_garbage_is_rejected_counted_and_the_next_message_handled(buses):
    sender, receiver = buses("sender"), buses("receiver")
    inbox = Inbox()
    decoder = wire.Decoder(Control, where="test control")
    receiver.subscribe(KEYS.control, decoder, inbox)
    publisher = sender.publisher(KEYS.control)
    publisher.put(b"\xc1 not msgpack")
    publisher.put(wire.encode(states(0)))  # a message of another kind
    assert sender.put(publisher, control("learner")) == len(wire.encode(control("learner")))
    assert inbox.wait(1) == [control("learner")]
    assert decoder.rejected == {"malformed": 1, "unexpected-kind": 1}
    assert receiver.rejected == 2 and sender.rejected == 0


def test_with_payload_the_handler_gets_the_bytes_that_were_sent(buses):
    sender, receiver = buses("sender"), buses("receiver")
    inbox = Inbox()
    receiver.subscribe(KEYS.all_states, wire.Decoder(StateBatch), inbox, with_payload=True)
    payload = wire.encode(states(3))
    sender.publisher(KEYS.states("rig-0")).put(payload)
    ((message, received),) = inbox.wait(1)
    assert message.seq == 3 and received == payload


def test_each_bus_delivers_on_its_own_thread_and_a_blocked_handler_holds_back_only_its_own_bus(buses):
    sender, slow, fast = buses("sender"), buses("slow"), buses("fast")
    release = threading.Event()
    blocked = Inbox()

    def stuck(message):
        blocked(message)
        assert release.wait(WAIT_S)

    fast_inbox = Inbox()
    slow.subscribe(KEYS.control, wire.Decoder(Control), stuck)
    fast.subscribe(KEYS.control, wire.Decoder(Control), fast_inbox)
    publisher = sender.publisher(KEYS.control, priority=HIGH)
    for role in ("a", "b", "c"):
        sender.put(publisher, control(role))  # returns at once: the putter never runs a handler
    assert [c.role for c in fast_inbox.wait(3)] == ["a", "b", "c"]
    assert [c.role for c in blocked.wait(1)] == ["a"]  # b and c wait behind the blocked handler
    assert len(blocked.messages) == 1
    release.set()
    assert [c.role for c in blocked.wait(3)] == ["a", "b", "c"]  # in the order published
    assert blocked.threads == {"loopback-slow"} and fast_inbox.threads == {"loopback-fast"}


def test_a_recovering_subscription_that_joins_late_gets_what_recovering_publishers_kept(buses):
    sender, receiver = buses("sender"), buses("receiver")
    kept, plain = sender.publisher(KEYS.states("rig-0"), recover=True), sender.publisher(KEYS.states("rig-1"))
    for seq in range(RECOVER_SAMPLES + 2):
        sender.put(kept, states(seq))
    sender.put(plain, states(0, rig="rig-1"))  # a plain publisher keeps nothing
    late, late_plain = Inbox(), Inbox()
    receiver.subscribe(KEYS.all_states, wire.Decoder(StateBatch), late, recover=True)
    receiver.subscribe(KEYS.all_states, wire.Decoder(StateBatch), late_plain)
    sender.put(kept, states(RECOVER_SAMPLES + 2))
    got = late.wait(RECOVER_SAMPLES + 1)
    assert [b.seq for b in got] == list(range(2, RECOVER_SAMPLES + 3))  # the last RECOVER_SAMPLES, then the new one
    assert [b.seq for b in late_plain.wait(1)] == [RECOVER_SAMPLES + 2]


def test_a_query_gets_the_first_valid_answer_or_none(buses):
    learner, actor = buses("learner"), buses("actor")
    decoder = wire.Decoder(Control)
    assert actor.query(KEYS.weights_latest, decoder, timeout_s=WAIT_S) is None  # nobody serves: at once
    latest: list[bytes | None] = [None]
    learner.serve(KEYS.weights_latest, lambda: latest[0])
    assert actor.query(KEYS.weights_latest, decoder, timeout_s=WAIT_S) is None  # served, nothing to say yet
    latest[0] = wire.encode(control("actor"))
    assert actor.query(KEYS.weights_latest, decoder, timeout_s=WAIT_S) == control("actor")
    latest[0] = b"garbage"
    assert actor.query(KEYS.weights_latest, decoder, timeout_s=WAIT_S) is None and decoder.rejected == {"malformed": 1}


def test_a_query_answered_after_its_timeout_gets_none(buses):
    learner, actor = buses("learner"), buses("actor")
    release = threading.Event()

    def late() -> bytes:
        assert release.wait(WAIT_S)
        return wire.encode(control())

    learner.serve(KEYS.weights_latest, late)
    t0 = time.monotonic()
    assert actor.query(KEYS.weights_latest, wire.Decoder(Control), timeout_s=0.2) is None
    assert 0.2 <= time.monotonic() - t0 < WAIT_S
    release.set()


def test_a_closed_bus_delivers_nothing_more_and_refuses_to_put(buses):
    sender, receiver = buses("sender"), buses("receiver")
    inbox = Inbox()
    receiver.subscribe(KEYS.control, wire.Decoder(Control), inbox)
    publisher, own = sender.publisher(KEYS.control), receiver.publisher(KEYS.control)
    sender.put(publisher, control("a"))
    inbox.wait(1)
    receiver.close()
    assert not receiver._thread.is_alive()  # the thread that would deliver has ended
    sender.put(publisher, control("b"))
    assert inbox.messages == [control("a")] and not publisher.matching_status.matching
    with pytest.raises(RuntimeError, match="closed"):
        receiver.put(own, control())
    receiver.close()  # twice is harmless


def test_a_key_that_is_not_a_key_expression_is_refused_when_declared(buses):
    bus = buses("a")
    for bad in ("a//b", "/leading", ""):
        with pytest.raises(ValueError, match="not a Zenoh key expression"):
            bus.publisher(bad)
    with pytest.raises(TypeError, match="priority"):
        bus.publisher(KEYS.control, priority=1)


def test_a_handler_that_raises_is_logged_and_the_bus_goes_on(buses, caplog):
    sender, receiver = buses("sender"), buses("receiver")
    inbox = Inbox()

    def flaky(message):
        if message.role == "a":
            raise RuntimeError("handler bug")
        inbox(message)

    receiver.subscribe(KEYS.control, wire.Decoder(Control), flaky)
    publisher = sender.publisher(KEYS.control)
    sender.put(publisher, control("a"))
    sender.put(publisher, control("b"))
    assert inbox.wait(1) == [control("b")]
    assert "handler for labyrinth/loop/control failed" in caplog.text
