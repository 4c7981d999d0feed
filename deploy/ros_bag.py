"""Record the rig's topics off Zenoh into MCAP, and replay them onto Zenoh (``labyrinth record`` / ``replay``).

::

    with Recorder(session, names, "run.mcap") as rec:     # every sample on the state and command keys
        stop.wait()                                       # ... until told; rec.counts per topic
    counts = replay(session, "run.mcap", names, topics="state", rate=1.0, stop=stop)

- The recorder listens on :attr:`RosNames.state_key` and
  :attr:`RosNames.command_key` and writes each sample's payload untouched,
  with its arrival time (:mod:`common.ros.mcap`): a StateEstimateSub's ball
  image goes into the file as it came. Under rmw_zenoh's keys it is a node
  (``labyrinth_record``) with a subscription to each.
- The replayer publishes each message's bytes on the key a rig publishes on
  (:attr:`RosNames.state_key`, :attr:`RosNames.command_key`; a node
  ``labyrinth_replay`` under rmw_zenoh's keys), ``log_time`` deltas divided by ``rate``
  apart, in file order, reliably (``CongestionControl.BLOCK``) and at one
  priority, so the two topics keep their order. With rmw_zenoh keys each
  sample carries a fresh attachment (a GID per topic, sequence numbers from
  1, the source timestamp now), so an actor listening does not refuse the
  states as stale. ``topics="state"`` replays the sensing only: an actor
  listening then computes its own commands, to be compared with the
  recorded ones.
"""
from __future__ import annotations

import contextlib
import logging
import threading
import time
from functools import partial
from pathlib import Path
from typing import Iterator

import zenoh

from common.ros import mcap as ros_mcap
from common.ros.graph import RosNode
from common.ros.keys import Attachment, AttachmentSource, RosNames
from common.wire.transport import Bus

log = logging.getLogger(__name__)

REPLAY_TOPICS = ("state", "all")


class Recorder:
    """The rig's state and command topics, from Zenoh into an MCAP file, as they arrive."""

    def __init__(self, session: zenoh.Session, names: RosNames, path: str | Path):
        self.names = names
        topics = ros_mcap.rig_topics(names)
        self.state_topic, self.command_topic = topics
        self.writer = ros_mcap.McapWriter(path, topics)
        self._arrived = threading.Condition()
        self._subscribers = []
        self.node = RosNode(session, names, "labyrinth_record")
        try:
            for key, topic, name in ((names.state_key, self.state_topic, names.state_topic),
                                     (names.command_key, self.command_topic, names.command_topic)):
                self.node.subscription(name, topics[topic], depth=10)
                self._subscribers.append(session.declare_subscriber(key, partial(self._on_sample, topic)))
            self.node.probe(names.state_topic, names.state_kind)
        except Exception:
            self.close()
            raise
        log.info("record: %s from %s and %s from %s into %s", self.state_topic, names.state_key, self.command_topic,
                 names.command_key, path)

    def _on_sample(self, topic: str, sample: zenoh.Sample) -> None:
        attachment = Attachment.parse(sample.attachment)
        stamp = attachment.timestamp_ns if attachment is not None else None
        sequence = attachment.sequence if attachment is not None else None
        self.writer.write(topic, sample.payload.to_bytes(), publish_time_ns=stamp, sequence=sequence)
        with self._arrived:
            self._arrived.notify_all()

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far, per topic."""
        return dict(self.writer.counts)

    def wait_for(self, least: dict[str, int], timeout_s: float) -> bool:
        """Whether, within ``timeout_s``, every topic of ``least`` has at least that many messages."""
        deadline = time.monotonic() + timeout_s
        with self._arrived:
            while any(self.writer.counts[t] < n for t, n in least.items()):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._arrived.wait(left)
            return True

    def close(self) -> None:
        """Stop listening, then write the file's summary."""
        for subscriber in self._subscribers:
            try:
                subscriber.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        self._subscribers.clear()
        self.node.close()
        self.writer.close()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def replay(session: zenoh.Session, path: str | Path, names: RosNames, *, topics: str = "state", rate: float = 1.0,
           stop: threading.Event | None = None, wait_s: float = 0.0) -> dict[str, int]:
    """Publish the recording's messages of ``topics`` (``state`` or ``all``) with their timing over ``rate``;
    the count published per topic. ``wait_s`` > 0 first waits that long for a subscriber to the states
    (Zenoh keeps nothing for one that is not there yet) and raises RosMcapError if none comes."""
    if topics not in REPLAY_TOPICS:
        raise ValueError(f"replay: topics {topics!r} must be one of {REPLAY_TOPICS}")
    if not rate > 0:
        raise ValueError(f"replay: rate {rate} must be > 0 (2: twice as fast)")
    every = ros_mcap.rig_topics(names)
    state_topic, command_topic = every
    wanted = {t: k for t, k in every.items() if topics == "all" or t == state_topic}
    messages = ros_mcap.read(path, wanted)  # checks the file before anything is declared
    keys = {state_topic: names.state_key, command_topic: names.command_key}
    node = RosNode(session, names, "labyrinth_replay")
    for topic, name in ((state_topic, names.state_topic), (command_topic, names.command_topic)):
        if topic in wanted:
            node.publisher(name, wanted[topic], depth=10)
    publishers = {t: session.declare_publisher(keys[t], congestion_control=zenoh.CongestionControl.BLOCK) for t in wanted}
    attach = {t: AttachmentSource() for t in wanted} if names.attached else {}
    counts = {t: 0 for t in wanted}
    stop = stop or threading.Event()
    try:
        until = time.monotonic() + wait_s
        if wait_s > 0 and not Bus.wait_for_subscribers(publishers[state_topic], stop, what="the actor's states",
                                                       give_up=lambda: time.monotonic() >= until):
            if stop.is_set():
                return counts
            raise ros_mcap.RosMcapError(f"replay {path}: nobody subscribes to {names.state_key} after "
                                        f"{wait_s:g} s; start the actor first (its --ros-* names must match), "
                                        "or pass --wait 0 to replay regardless")
        first_ns = start = None
        for message in messages:
            if first_ns is None:
                first_ns, start = message.log_time_ns, time.monotonic()
            due = start + (message.log_time_ns - first_ns) * 1e-9 / rate
            if stop.wait(max(0.0, due - time.monotonic())):
                break
            attachment = attach[message.topic].next() if attach else None
            publishers[message.topic].put(message.payload, attachment=attachment)
            counts[message.topic] += 1
    finally:
        for publisher in publishers.values():
            publisher.undeclare()
        node.close()
    return counts


@contextlib.contextmanager
def rig_topics(args) -> Iterator[tuple[zenoh.Session, RosNames, threading.Event]]:
    """What ``record`` and ``replay`` start with: the rig's ROS names from the command line, a Zenoh session
    closed at the end, and an event that SIGINT, SIGTERM and SIGHUP set (their handlers restored after); an MCAP
    file that cannot be used is a UsageError."""
    import signal

    from common.ros.mcap import RosMcapError
    from common.wire.transport import open_session
    from deploy import net, options
    from deploy.errors import UsageError

    names = options.RosOptions.from_args(args).config().names
    stop = threading.Event()
    previous = net.on_signals(lambda name: stop.set())
    try:
        session = open_session(net.transport_config(args))
        try:
            yield session, names, stop
        except RosMcapError as exc:
            raise UsageError(str(exc)) from None
        finally:
            session.close()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
