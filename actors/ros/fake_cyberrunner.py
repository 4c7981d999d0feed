"""A CyberRunner without a board: the simulated rig behind the real rig's ROS 2 interface.

It speaks what a CyberRunner graph speaks over Zenoh, in either key format
(:mod:`common.ros.keys`): the estimator's message (StateEstimateSub with a
blank ball image, or StateEstimate) on its topic, in the rig's frame, with
NaN for ``x_b`` once the ball has fallen (the estimator's "not seen");
DynamixelVel on the driver's topic, mapped back to tilt rates;
the DynamixelReset service, which starts the next episode (seed ``seed``,
then ``seed + 1``, ...). Two clocks:

- ``lockstep``: the simulator steps once per command received, and publishes
  the state it reaches (an episode through it equals one on the simulator
  with the same seed);
- ``realtime``: the simulator steps at the camera's rate with the latest
  command held, as a board would, and keeps publishing while nobody drives.

With rmw_zenoh's keys it is a node of the ROS graph (``cyberrunner_fake``:
its publisher, subscription and service server, :mod:`common.ros.graph`).
``pause()`` stops the state stream (the estimator stalls) for the watchdog's
tests; ``commands`` keeps what arrived, with its arrival time.
"""
from __future__ import annotations

import logging
import threading
import time

import numpy as np
import zenoh

from actors.sim.rig import SimRig
from common.pacing import Pacer
from common.rig import FELL_CODE, RUN_CODE
from actors.sim.config import RigConfig
from actors.ros.config import RosRigConfig
from common.layout import Layout
from common.ros.graph import RosNode
from common.ros.keys import AttachmentSource
from common.ros.messages import COMMAND, RESET, RESET_REQUEST, RESET_RESPONSE, RosPayloadError, decode, decode_command, encode, \
    encode_state

log = logging.getLogger(__name__)

CLOCKS = ("lockstep", "realtime")


class FakeCyberRunner:
    """A simulated rig serving the CyberRunner topics and reset service on one Zenoh session."""

    def __init__(self, session: zenoh.Session, layout: Layout, config: RigConfig, ros: RosRigConfig, *,
                 seed: int = 0, clock: str = "lockstep"):
        if clock not in CLOCKS:
            raise ValueError(f"fake rig: clock {clock!r} must be one of {CLOCKS}")
        self.session, self.layout, self.ros, self.clock = session, layout, ros, clock
        self.sim = SimRig(layout, config)
        self.dt = config.dt
        self.next_seed = seed
        self.episodes = 0
        self.commands: list[tuple[float, np.ndarray]] = []
        """(monotonic time, (vel_1, vel_2)) of every command received."""
        self.published = 0
        self.rejected = 0
        self._held = np.zeros(2)
        self._estimate = np.zeros(6)
        self._lock = threading.Lock()
        self._streaming = threading.Event()
        self._stopped = threading.Event()
        self._started = False
        names = ros.names
        self._kind = names.state_kind
        self._attach = AttachmentSource() if names.attached else None
        self.node = RosNode(session, names, "cyberrunner_fake")
        self.node.publisher(names.state_topic, self._kind, depth=10)
        self.node.subscription(names.command_topic, COMMAND, depth=1)
        self.node.server(names.reset_service, RESET)
        self._states = session.declare_publisher(names.state_key, congestion_control=zenoh.CongestionControl.BLOCK)
        self._entities = [
            self._states,
            session.declare_subscriber(names.command_key, self._on_command),
            session.declare_queryable(names.reset_key, self._on_reset),
        ]
        self._ticker = threading.Thread(target=self._tick, name="fake-rig-camera", daemon=True)
        if clock == "realtime":
            self._ticker.start()

    # -- the rig's side ---------------------------------------------------------------
    def _on_reset(self, query: zenoh.Query) -> None:
        try:
            decode(RESET_REQUEST, query.payload.to_bytes() if query.payload is not None else b"")
        except RosPayloadError as exc:
            self.rejected += 1
            query.reply_err(str(exc))
            return
        self.start_episode()
        attachment = self._attach.next() if self._attach is not None else None
        query.reply(str(query.key_expr), encode(RESET_RESPONSE, (1,)), attachment=attachment)

    def start_episode(self) -> None:
        """Put the ball at the start (the next seed) and publish where it is."""
        with self._lock:
            self._estimate = self.sim.reset(self.next_seed).estimate[0].copy()
            self.next_seed += 1
            self.episodes += 1
            self._held = np.zeros(2)
            self._started = True
            self._streaming.set()
        if self.clock == "lockstep":
            self._publish()

    def _on_command(self, sample: zenoh.Sample) -> None:
        try:
            velocities = decode_command(sample.payload.to_bytes())
        except RosPayloadError:
            self.rejected += 1
            return
        self.commands.append((time.monotonic(), velocities))
        command = self.ros.command_of(velocities) if np.isfinite(velocities).all() else np.zeros(2)
        with self._lock:
            self._held = command
            if self.clock != "lockstep" or not self._started or self.sim.codes[0] != RUN_CODE:
                return  # realtime steps on its clock; an episode over steps nothing (its stop is its last command)
            self._estimate = self.sim.step(command).estimate[0].copy()
        self._publish()

    def _tick(self) -> None:
        pacer = Pacer(self.dt)
        while not self._stopped.is_set():
            pacer.wait()
            if not self._started:
                continue
            with self._lock:  # past the goal too: the estimator goes on seeing the ball at rest
                self._estimate = self.sim.step(self._held).estimate[0].copy()
            self._publish()

    def _publish(self) -> None:
        if not self._streaming.is_set() or self._stopped.is_set():
            return
        with self._lock:
            if self.sim.codes[0] == FELL_CODE:
                state = np.full(6, np.nan)  # the estimator does not see the ball
            else:
                state = self.ros.to_rig(self._estimate)
        attachment = self._attach.next() if self._attach is not None else None
        try:
            self._states.put(encode_state(state, self._kind), attachment=attachment)
            self.published += 1
        except Exception:  # noqa: BLE001 - the session closed under the camera thread
            pass

    # -- for tests ------------------------------------------------------------------
    def pause(self) -> None:
        """Stop publishing states (the estimator stalls)."""
        self._streaming.clear()

    def resume(self) -> None:
        self._streaming.set()

    def close(self) -> None:
        self._stopped.set()
        if self._ticker.is_alive():
            self._ticker.join(timeout=1.0)
        for entity in self._entities:
            try:
                entity.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self.node.close()

    def __enter__(self) -> "FakeCyberRunner":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
