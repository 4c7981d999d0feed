"""A stock CyberRunner for the tests, on the wire of tests/cyberrunner_wire.py (nothing of the project's ROS code).

It serves what upstream's nodes serve (thomasbi1/cyberrunner, ``docs/05_train.md``: ``estimator_sub``,
``cyberrunner_dynamixel``):

- ``estimator_sub``: StateEstimateSub on ``cyberrunner_state_estimation/estimate_subimg`` at 55 Hz, the ball
  measured from the board's centre (upstream's maze frame, ``core/plate_pose.py``), NaN in ``x_b`` when it is
  not seen, a blank 64x64 8UC3 image; or StateEstimate on ``stateEstimation`` (its ``estimator`` node);
- ``cyberrunner_dynamixel``: DynamixelVel heard on ``cyberrunner_dynamixel/cmd``, held until the next one as
  the servos hold a moving speed; DynamixelReset on ``cyberrunner_dynamixel/reset``, answered as CycloneDDS
  pads a one-byte response (``00 01 00 03 01 00 00 00``);
- under rmw_zenoh's keys, the attachment on every sample and the two nodes' liveliness tokens, as rmw_zenoh's
  design.md has them; it keeps every token it sees, to check others' by.

The ball itself rolls in the project's simulator (physics, not wire): a servo speed of ``v`` units turns its
tilt at ``-v * 0.229 rpm`` (a Dynamixel X's unit; upstream's env drives with ``vel = -action * 200``).
``commands`` keeps every command with its arrival time (``time.monotonic``), for the stop timings.
"""
from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass

import numpy as np
import zenoh

from actors.sim.rig import SimRig
from common.rig import FELL_CODE
from tests import cyberrunner_wire as wire

RAD_S_PER_UNIT = 0.229 * 2 * math.pi / 60
FRAME_S = 1 / 55
VEL_LIMIT = 200.0
"""Upstream's env never sends more than this (``max_angle_vel = 200``); the project's default limit too."""


@dataclass(frozen=True)
class Command:
    at: float
    """time.monotonic() on arrival."""
    vel: tuple[float, float]
    header: bytes
    attachment: bytes | None

    @property
    def zero(self) -> bool:
        return self.vel == (0.0, 0.0)


class IndependentCyberRunner:
    """The stock rig's topics and service on one Zenoh session, the ball in the simulator, at the camera's rate."""

    def __init__(self, session: zenoh.Session, layout, rig_config, *, keys: str = "bridge", domain: int = 0,
                 state_type: str = "StateEstimateSub", seed: int = 0, tokens: bool = True, state_hash: str | None = None,
                 offset_m: tuple[float, float] = (0.0, 0.0)):
        self.session, self.layout, self.keys, self.domain = session, layout, keys, domain
        self.sim = SimRig(layout, rig_config)
        self.sub = state_type == "StateEstimateSub"
        self.state_name = wire.STATE_SUB if self.sub else wire.STATE
        self.state_topic = "/cyberrunner_state_estimation/estimate_subimg" if self.sub else "/stateEstimation"
        self.offset = np.array([*offset_m, 0, 0, 0, 0], dtype=float)
        """Added to every position sent (a rig whose estimator measures from elsewhere)."""
        self.state_key = wire.data_key(keys, domain, self.state_topic, self.state_name)
        if state_hash is not None:  # another build of cyberrunner_interfaces: the same names, another hash
            self.state_key = self.state_key.rsplit("/", 1)[0] + "/" + state_hash
        self.command_key = wire.data_key(keys, domain, "/cyberrunner_dynamixel/cmd", wire.COMMAND)
        self.reset_key = wire.data_key(keys, domain, "/cyberrunner_dynamixel/reset", wire.RESET)
        self.commands: list[Command] = []
        self.resets: list[tuple[float, int]] = []
        """(time, max_temp) of every reset request."""
        self.starts: list[np.ndarray] = []
        """The ball's (x, y) from the board's centre at each episode's start."""
        self.published = 0
        self.seen_tokens: set[str] = set()
        self._seed = seed
        self._held = np.zeros(2)
        self._estimate: np.ndarray | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._gid = os.urandom(16)
        self._sequence = 0
        self._entities = [session.declare_subscriber(self.command_key, self._on_command),
                          session.declare_queryable(self.reset_key, self._on_reset)]
        self._states = session.declare_publisher(self.state_key, congestion_control=zenoh.CongestionControl.BLOCK)
        self._tokens = []
        if keys == "rmw_zenoh":
            self._entities.append(session.liveliness().declare_subscriber("@ros2_lv/**", self._on_token, history=True))
            if tokens:
                self._declare_tokens(state_hash)
        self._camera = threading.Thread(target=self._run, name="independent-camera", daemon=True)
        self._camera.start()

    # -- rmw_zenoh's graph ----------------------------------------------------------------------------------------
    def _declare_tokens(self, state_hash: str | None) -> None:
        zid = str(self.session.info.zid())
        estimator = wire.token(self.domain, zid, 0, 0, "NN", "/", "cyberrunner_state_estimation")
        publisher = wire.token(self.domain, zid, 0, 10, "MP", "/", "cyberrunner_state_estimation", self.state_topic,
                               self.state_name, "::,10:,:,:,,")
        if state_hash is not None:
            publisher = publisher.replace(wire.rihs01(self.state_name), state_hash)
        driver = wire.token(self.domain, zid, 1, 1, "NN", "/", "cyberrunner_dynamixel")
        cmd = wire.token(self.domain, zid, 1, 11, "MS", "/", "cyberrunner_dynamixel", "/cyberrunner_dynamixel/cmd",
                         wire.COMMAND, "::,1:,:,:,,")
        reset = wire.token(self.domain, zid, 1, 12, "SS", "/", "cyberrunner_dynamixel", "/cyberrunner_dynamixel/reset",
                           wire.RESET, "::,10:,:,:,,")
        for key in (estimator, publisher, driver, cmd, reset):
            self._tokens.append(self.session.liveliness().declare_token(key))

    def _on_token(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if sample.kind == zenoh.SampleKind.PUT:
            self.seen_tokens.add(key)
        else:
            self.seen_tokens.discard(key)

    def _attachment(self) -> bytes | None:
        if self.keys != "rmw_zenoh":
            return None
        self._sequence += 1
        return wire.attachment(self._sequence, time.time_ns(), self._gid)

    # -- the driver ------------------------------------------------------------------------------------------------
    def _on_command(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        vel = wire.command_of(payload)
        self.commands.append(Command(time.monotonic(), vel, payload[:4], attachment))
        with self._lock:
            self._held = -np.asarray(vel, dtype=float) * RAD_S_PER_UNIT if np.isfinite(vel).all() else np.zeros(2)

    def _on_reset(self, query: zenoh.Query) -> None:
        max_temp = wire.reset_request_of(query.payload.to_bytes())
        self.resets.append((time.monotonic(), max_temp))
        with self._lock:
            self._estimate = self.sim.reset(self._seed).estimate[0].copy()
            self._seed += 1
            self._held = np.zeros(2)
            self.starts.append(self._estimate[:2].copy())
        attachment = self._attachment()
        query.reply(query.key_expr, wire.PADDED_RESET_REPLY, **({"attachment": attachment} if attachment else {}))

    # -- the camera and the estimator ------------------------------------------------------------------------------
    def start(self) -> None:
        """Put a ball at the start without a reset (the rig's ``--ros-reset none`` or ``key``)."""
        with self._lock:
            self._estimate = self.sim.reset(self._seed).estimate[0].copy()
            self._seed += 1
            self.starts.append(self._estimate[:2].copy())

    def _run(self) -> None:
        due = time.monotonic()
        while not self._stop.is_set():
            due += FRAME_S
            self._stop.wait(max(0.0, due - time.monotonic()))
            with self._lock:
                if self._estimate is None or self.sim.codes[0] == FELL_CODE:  # no ball on the board (yet)
                    state = np.full(6, np.nan)
                else:
                    self._estimate = self.sim.step(self._held).estimate[0].copy()
                    state = self._estimate + self.offset if self.sim.codes[0] != FELL_CODE else np.full(6, np.nan)
            payload = wire.state_estimate_sub(state) if self.sub else wire.state_estimate(state)
            attachment = self._attachment()
            try:
                self._states.put(payload, **({"attachment": attachment} if attachment else {}))
                self.published += 1
            except Exception:  # noqa: BLE001 - the session closed under the camera
                return

    # -- what the tests read ----------------------------------------------------------------------------------------
    def listened_to(self) -> bool:
        """Whether something subscribes to the states."""
        return self._states.matching_status.matching

    def first_zero_after(self, t: float) -> Command | None:
        return next((c for c in list(self.commands) if c.at > t and c.zero), None)

    def close(self) -> None:
        self._stop.set()
        self._camera.join(timeout=2)
        for entity in [*self._tokens, *self._entities, self._states]:
            try:
                entity.undeclare()
            except Exception:  # noqa: BLE001
                pass

    def __enter__(self) -> "IndependentCyberRunner":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
