"""The physical rig over ROS 2 through Zenoh: the simulated rig's interface, for a real board.

::

    with RosRig(session, layout, rig_config, RosRigConfig(keys="bridge"), reporter=report) as rig:
        rig.rehearse_with(lambda: controller)  # the real-time loop's trick: warm the step while a frame comes
        obs = rig.reset(seed)                  # reset (service, key press or none), wait for the ball at rest
        while obs.running[0]:
            u = controller.act(obs.estimate[0], context)
            obs = rig.step(u)

Each step sends the command (clamped to the tilt-rate limit, mapped to the
servos' speeds by :class:`~actors.ros.config.RosRigConfig`) and returns with
the next valid state the estimator publishes: the rig sets the pace
(``paced``), so the actor does not sleep as well. Safety comes first:

- a state that is malformed, stale, non-finite or off the board is refused
  and counted (``refused`` by reason, ``actor/states_refused``), and zero
  velocity goes out at once, as for any state the step cannot use;
- a NaN position is the estimator's "ball not seen"; ``lost_frames`` of them
  in a row (or no state at all for as long) end the episode as a fall;
- an episode starts only with the ball within ``start_tolerance_m`` of the
  board's start (a wrong frame would drive from the wrong place);
- a watchdog thread sends zero velocity when no valid state, or no command,
  has come for ``watchdog_frames`` periods (a stalled estimator, a hung
  actor); a non-finite command is replaced by zero and counted;
- at every episode's end, and on :meth:`close` (which the ``with`` block
  calls on Ctrl-C, SIGTERM, SIGHUP or an error: ``labyrinth`` turns those
  signals into an exception, :mod:`deploy.stopping`), zero velocity is sent,
  reliably, first thing.

With rmw_zenoh's keys the rig is a ROS node (``labyrinth_rig``,
:mod:`common.ros.graph`): its subscription, publisher and client are in the
graph, and a publisher, driver or service of the same names with other
message definitions (another type hash) is said in one line, and named in
the error when no ball comes.

While it waits, the step sleeps until ``warm_ms`` before the next frame is
due (a period after the last one), then rehearses the controller's step on
the last state between short polls until the frame comes
(:mod:`actors.ros.frame_wait`): the frame's own step runs on warm caches.

The real rig has no hidden truth: ``true_state`` and ``true_progress`` are
the estimate's, which is what the method's own table scored on the rig.
"""
from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import Callable

import numpy as np
import zenoh

from actors.ros.collector import QuietCollector
from actors.ros.frame_wait import FrameCounter
from common.rig import FELL_CODE, GOAL_CODE, RUN_CODE, STATUS_NAMES, TIMEOUT_CODE, RigStep
from actors.sim.config import RigConfig
from actors.ros.config import RigError, RosRigConfig
from common.wire import metrics as m
from common.geometry import BoardGeometry, PathTracker, Progress
from common.layout import Layout
from common.ros.graph import RosNode
from common.ros.keys import AttachmentSource, Attachment
from common.ros.messages import COMMAND, RESET, RESET_REQUEST, RESET_RESPONSE, RosPayloadError, decode, decode_state, encode, \
    encode_command

log = logging.getLogger(__name__)

ZERO = np.zeros(2)
FRAME_FIX = ("is the frame right? The stock estimator measures from the board's centre (--ros-origin-x-m 0 "
             "--ros-origin-y-m 0, the defaults; docs/rig.md, 'The rig's frame'): fix --ros-origin-* and --ros-sign-*")
NODE_NAME = "labyrinth_rig"
"""The rig's node in the ROS graph (rmw_zenoh's keys)."""
POLL_S = 1e-4
"""Between two rehearsals, the poll for the frame lasts this long (a rehearsal of the network takes about half)."""


@dataclass(frozen=True)
class _Arrival:
    seq: int
    """Arrivals counted since the rig was opened."""
    state: np.ndarray
    """(6,) as the rig sent it (its frame)."""
    received: float
    """time.monotonic() on arrival."""
    transit_s: float
    """Age on arrival from the sample's source timestamp (0 when it has none)."""

    def age_ms(self) -> float:
        """Its age now: the transit, and the time since it arrived."""
        return (self.transit_s + time.monotonic() - self.received) * 1e3


class RosRig:
    """One ball on a physical board, driven through its ROS 2 topics over Zenoh."""

    n = 1
    paced = True
    """Each step returns with the next state: the rig's camera sets the control rate."""

    def __init__(self, session: zenoh.Session, layout: Layout, config: RigConfig, ros: RosRigConfig, *,
                 reporter: m.Reporter | None = None, prompt: Callable[[str], object] = input):
        self.layout, self.config, self.ros = layout, config, ros
        self.session, self.report, self.prompt = session, reporter, prompt
        self.geometry = BoardGeometry(layout)
        self.names = ros.names
        self.refused: Counter = Counter()
        """States refused, by reason: malformed, stale, non-finite, off-board."""
        self._last_refused: tuple[str, np.ndarray | None] | None = None
        self.bad_commands = 0
        self.watchdog_stops = 0
        self.frames_missed = 0
        self.collector = QuietCollector()
        """Holds Python's full garbage collections off during an episode (one at each reset instead)."""
        self.unseen = 0
        """States with the ball not seen (NaN position), over all episodes."""
        self.steps = 0
        self.codes = np.array([FELL_CODE])
        self._estimate = np.zeros((1, 6))
        self.tracker = PathTracker(self.geometry, 1, check_jumps=np.array([True]))
        self._cond = threading.Condition()
        self._latest: _Arrival | None = None
        self._arrivals = 0
        self._used: _Arrival | None = None
        self._engaged = False
        self._stalled = False
        self._last_command = self._last_valid = time.monotonic()
        self._attach = AttachmentSource() if self.names.attached else None
        self._closed = threading.Event()
        self._halted = threading.Event()
        """Set by :meth:`halt`: every command from then on is zero."""
        self._frames = FrameCounter() if ros.warm_ms > 0 else None
        """The arrivals, for a step that polls for the next one (with ``warm_ms``)."""
        self._rehearsal_failed = False
        self._controller_of: Callable[[], object] | None = None
        self._state_kind = self.names.state_kind
        self.node = RosNode(session, self.names, NODE_NAME)
        self.node.subscription(self.names.state_topic, self._state_kind, depth=1)
        self.node.publisher(self.names.command_topic, COMMAND, depth=1)
        if ros.reset == "service":
            self.node.client(self.names.reset_service, RESET)
        self.node.probe(self.names.state_topic, self._state_kind)
        self._commands = session.declare_publisher(self.names.command_key, congestion_control=zenoh.CongestionControl.DROP,
                                                   priority=zenoh.Priority.REAL_TIME, express=True)
        self._states = session.declare_subscriber(self.names.state_key, self._on_state)
        self._watchdog = threading.Thread(target=self._watch, name="rig-watchdog", daemon=True)
        self._watchdog.start()
        log.info("ros rig: states on %s, commands on %s, reset %s (%s)", self.names.state_key, self.names.command_key,
                 ros.reset, self.names.reset_key if ros.reset == "service" else "no service")

    # -- arrivals (Zenoh's thread) -----------------------------------------------
    def _on_state(self, sample: zenoh.Sample) -> None:
        received = time.monotonic()
        try:
            raw = decode_state(sample.payload.to_bytes(), self._state_kind)
        except RosPayloadError as exc:
            self._refuse("malformed", str(exc))
            if self._engaged:
                self.stop_motors()  # nothing the step can use came: hold the tilt now
            return
        transit = self._transit_s(sample)
        with self._cond:
            self._arrivals += 1
            self._latest = _Arrival(self._arrivals, raw, received, transit)
            if self._frames is not None:
                self._frames.set(self._arrivals)
            self._cond.notify_all()

    @staticmethod
    def _transit_s(sample: zenoh.Sample) -> float:
        """Seconds from the sample's source timestamp (rmw_zenoh's attachment, else Zenoh's own) to now."""
        attachment = Attachment.parse(sample.attachment)
        if attachment is not None:
            return max(0.0, time.time() - attachment.timestamp_ns * 1e-9)
        if sample.timestamp is not None:
            try:
                return max(0.0, time.time() - sample.timestamp.get_time().timestamp())
            except Exception:  # noqa: BLE001 - a timestamp this zenoh cannot read: no age from it
                return 0.0
        return 0.0

    def _refuse(self, reason: str, why: str, state: np.ndarray | None = None) -> None:
        self.refused[reason] += 1
        self._last_refused = (reason, state)
        if self.refused[reason] == 1:
            log.warning("ros rig: refused a state (%s): %s; further ones are counted in actor/states_refused", reason, why)
        if self.report is not None:
            self.report.count(m.STATES_REFUSED)

    def _next(self, after: int, timeout_s: float, rehearse: Callable[[], object] | None = None) -> _Arrival | None:
        """The newest arrival past ``after``, waiting up to ``timeout_s`` (rehearsing as it comes near)."""
        deadline = time.monotonic() + timeout_s
        self._approach(after, deadline, rehearse)
        with self._cond:
            while self._arrivals <= after:
                left = deadline - time.monotonic()
                if left <= 0 or self._closed.is_set():
                    return None
                self._cond.wait(left)
            return self._latest

    def _approach(self, after: int, deadline: float, rehearse: Callable[[], object] | None) -> None:
        """Sleep until ``warm_ms`` before the frame after ``after`` is due, then rehearse between polls until it
        comes, or until ``warm_ms`` past its time (then the caller waits as before). A rehearsal starts only if
        the last one's time fits before then, so that none holds up a frame by much."""
        latest, warm_s, frames = self._latest, self.ros.warm_ms * 1e-3, self._frames
        if rehearse is None or frames is None or self._rehearsal_failed or latest is None or latest.seq != after:
            return
        due = latest.received + self.config.dt
        with self._cond:
            while self._arrivals <= after and not self._closed.is_set():
                left = min(due - warm_s, deadline) - time.monotonic()
                if left <= 0:
                    break
                self._cond.wait(left)
        until, cost = min(deadline, due + warm_s), 0.0
        while frames.value == after and not self._closed.is_set():
            start = time.monotonic()
            if start + cost >= until:
                return
            try:
                rehearse()
            except Exception:  # noqa: BLE001 - a rehearsal is an optimisation: the step itself must go on
                self._rehearsal_failed = True
                log.exception("ros rig: the controller's rehearsal failed; the loop sleeps until each frame from now on")
                return
            cost = time.monotonic() - start
            frames.poll(after, min(until, time.monotonic() + POLL_S))

    def _verdict(self, arrival: _Arrival) -> tuple[str, np.ndarray]:
        """``ok``, ``unseen`` (NaN position) or a refusal reason, and the state in the project's frame."""
        state = self.ros.to_project(arrival.state)
        if np.isnan(arrival.state[:2]).any():
            return "unseen", state
        if not np.isfinite(state).all():
            return "non-finite", state
        if np.any(np.abs(state[:2]) > self.layout.half_extent + self.ros.board_margin_m):
            return "off-board", state
        if arrival.age_ms() > self.ros.stale_ms:
            return "stale", state
        return "ok", state

    def _take(self, timeout_s: float, after: int | None = None,
              rehearse: Callable[[], object] | None = None) -> tuple[str, np.ndarray | None]:
        """The next usable state past arrival ``after`` (default: the last one used): ``ok`` with it, or
        ``lost`` (not seen, or nothing valid, for ``timeout_s``)."""
        deadline = time.monotonic() + timeout_s
        if after is None:
            after = self._used.seq if self._used is not None else self._arrivals_now()
        unseen = 0
        while True:
            arrival = self._next(after, deadline - time.monotonic(), rehearse)
            if arrival is None:
                return "lost", None
            after = arrival.seq
            verdict, state = self._verdict(arrival)
            if verdict != "ok" and self._engaged:
                self.stop_motors()  # a state the step cannot use: hold the tilt now, not after the watchdog's frames
            if verdict == "ok":
                self._count_missed(arrival)
                if self._used is None:
                    self.node.unprobe(self.names.state_topic)  # the publisher's type matches: no need to listen twice
                self._used = arrival
                self._last_valid = time.monotonic()
                if self.report is not None:
                    self.report.sample(m.STATE_AGE_MS, arrival.age_ms())
                return "ok", state
            if verdict == "unseen":
                self.unseen += 1
                unseen += 1
                if unseen >= self.ros.lost_frames:
                    return "lost", None
            else:
                self._refuse(verdict, f"state {np.round(state, 4).tolist()} in the project's frame", state)

    def _arrivals_now(self) -> int:
        with self._cond:
            return self._arrivals

    def _count_missed(self, arrival: _Arrival) -> None:
        if self._used is None or not self._engaged:
            return
        missed = max(0, round((arrival.received - self._used.received) / self.config.dt) - 1)
        if missed:
            self.frames_missed += missed
            if self.report is not None:
                self.report.count(m.FRAMES_MISSED, missed)

    # -- commands -------------------------------------------------------------------
    def _put(self, velocities: np.ndarray, *, reliable: bool = False) -> None:
        if self._closed.is_set() or self._halted.is_set():
            velocities = ZERO  # a step on another thread after halt() or close() began: the motors stay stopped
        payload = encode_command(*velocities)
        attachment = self._attach.next() if self._attach is not None else None
        if reliable:  # a stop must arrive, even over a congested link
            self.session.put(self.names.command_key, payload, attachment=attachment,
                             congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.REAL_TIME)
        else:
            self._commands.put(payload, attachment=attachment)

    def _send(self, command: np.ndarray) -> None:
        command = np.asarray(command, dtype=float).reshape(-1)
        if command.shape != (2,) or not np.isfinite(command).all():
            self.bad_commands += 1
            log.warning("ros rig: command %s is not two finite numbers; zero velocity sent (%d so far)",
                        command.tolist(), self.bad_commands)
            command = ZERO
        rate = self.config.model.rate_max
        t0 = time.perf_counter()
        self._put(self.ros.velocities(np.clip(command, -rate, rate)))
        if self.report is not None:
            self.report.sample(m.SEND_MS, (time.perf_counter() - t0) * 1e3)
        self._last_command = time.monotonic()
        self._stalled = False

    def stop_motors(self) -> None:
        """Send zero velocity, reliably."""
        self._put(ZERO, reliable=True)

    def halt(self) -> None:
        """Zero velocity now, from any thread, and for every command after it: the run is stopping (an actor that
        still waits for its last labels before :meth:`close` must not hold the last command until the watchdog)."""
        self._halted.set()
        if not self._closed.is_set():  # closed: its zero went already
            self.stop_motors()

    def _watch(self) -> None:
        limit = self.ros.watchdog_frames * self.config.dt
        while not self._closed.wait(self.config.dt):
            if not self._engaged:
                continue
            now = time.monotonic()
            if now - self._last_valid > limit or now - self._last_command > limit:
                if not self._stalled:
                    self._stalled = True
                    self.watchdog_stops += 1
                    if self.report is not None:
                        self.report.count(m.WATCHDOG_STOPS)
                    log.warning("ros rig: watchdog: no %s for %d frames; zero velocity sent",
                                "valid state" if now - self._last_valid > limit else "command", self.ros.watchdog_frames)
                try:
                    self.stop_motors()
                except Exception:  # noqa: BLE001 - the session is closing; close() sends the last zero
                    return

    # -- episodes -------------------------------------------------------------------
    def reset(self, seed: int = 0) -> RigStep:
        """Stop the motors, reset the board (service, key press or none), wait for the ball at rest.

        ``seed`` is the simulator's; a physical board has its own chance (it is logged, for the record).
        """
        if self._engaged:  # an episode cut short; one that ended has had its stop
            self._engaged = False
            self.stop_motors()
        self.collector.between_episodes()  # the motors are stopped: the full collection happens here, not in a frame
        self._used = None
        mark = self._arrivals_now()  # the first state after the reset may come before its reply
        if self.ros.reset == "service":
            self._call_reset()
        elif self.ros.reset == "key":
            self.prompt(f"rig: put the ball at the start of {self.layout.name} and press Enter ")
        settled, deadline, state = 0, time.monotonic() + self.ros.reset_timeout_s, None
        while settled < self.ros.settle_frames:
            verdict, state = self._take(max(0.0, deadline - time.monotonic()), after=mark if self._used is None else None)
            if verdict != "ok":
                settled = 0
                if time.monotonic() >= deadline:
                    raise RigError(self._nothing_seen())
                continue
            settled += 1
        self._check_start(state)
        self.tracker.reset(state[None, :2])
        self.steps = 0
        self.codes = np.array([RUN_CODE])
        self._estimate = state[None].copy()
        self._last_command = self._last_valid = time.monotonic()
        self._engaged = True
        log.info("rig: episode (seed %d) starts at %s", seed, np.round(state[:2], 4).tolist())
        return RigStep(self._estimate.copy(), self.waypoint, self.codes.copy(), 0)

    def _nothing_seen(self) -> str:
        refused = self._last_refused
        if self.node.mismatches:
            why = self.node.mismatches[0]
        elif refused is not None and refused[0] == "off-board" and refused[1] is not None:
            seen, raw = np.round(refused[1][:2], 4).tolist(), np.round(self.ros.to_rig(refused[1])[:2], 4).tolist()
            why = (f"the ball was seen off the board, at {seen} m from its centre ({raw} as the rig sent it): "
                   f"{FRAME_FIX}")
        else:
            why = ("is the estimator publishing (and the bridge or rmw_zenoh running)? `labyrinth record` shows what "
                   "arrives; --ros-keys, --ros-namespace, --ros-state-topic and --ros-state-type must match the rig")
        return (f"rig: no ball seen on {self.names.state_key} for {self.ros.reset_timeout_s:.0f} s after the reset; "
                f"{why}")

    def _check_start(self, state: np.ndarray) -> None:
        """Refuse an episode whose ball is not at the start: the frame (or the ball) is wrong."""
        off = float(np.linalg.norm(state[:2] - self.layout.start))
        if off <= self.ros.start_tolerance_m:
            return
        seen = np.round(state[:2], 4).tolist()
        raw = np.round(self.ros.to_rig(state)[:2], 4).tolist()
        raise RigError(f"rig: the ball is {1e3 * off:.0f} mm from the start of {self.layout.name} (seen at {seen} m "
                       f"from the board's centre, {raw} as the rig sent it), more than --ros-start-tolerance-m "
                       f"{self.ros.start_tolerance_m}; no episode starts. {FRAME_FIX}, or put the ball at the start")

    def _call_reset(self) -> None:
        """Call the reset service, again until it answers or ``reset_timeout_s`` is up (a service that is not
        there yet, or whose declaration is still on its way, answers nothing at once)."""
        payload = encode(RESET_REQUEST, (self.ros.reset_max_temp,))
        deadline = time.monotonic() + self.ros.reset_timeout_s
        while True:
            attachment = self._attach.next() if self._attach is not None else None
            left = deadline - time.monotonic()
            for reply in self.session.get(self.names.reset_key, payload=payload, attachment=attachment,
                                          timeout=max(0.1, min(left, 5.0))):
                self._check_reset_reply(reply)
                return
            if time.monotonic() >= deadline:
                why = next((line for line in self.node.mismatches if self.names.topic(self.names.reset_service) in line),
                           "is cyberrunner_dynamixel running and bridged? Without a reload mechanism use --ros-reset key")
                raise RigError(f"rig: no reply from the reset service on {self.names.reset_key} within "
                               f"{self.ros.reset_timeout_s:.0f} s; {why}")
            time.sleep(0.05)

    def _check_reset_reply(self, reply) -> None:
        if reply.ok is None:
            raise RigError(f"rig: the reset service on {self.names.reset_key} answered an error: "
                           f"{reply.err.payload.to_bytes()!r}")
        try:
            (success,) = decode(RESET_RESPONSE, reply.ok.payload.to_bytes())
        except RosPayloadError as exc:
            raise RigError(f"rig: the reset service's reply is not a DynamixelReset response: {exc}") from None
        if success != 1:
            raise RigError(f"rig: the reset service answered success={success}; check the servo driver's log")

    @property
    def dt(self) -> float:
        """The control period (s): the camera's."""
        return self.config.dt

    @property
    def rate_max(self) -> float:
        """The largest tilt-rate command sent (rad/s; the model's)."""
        return self.config.model.rate_max

    def rehearse_with(self, controller_of: Callable[[], object] | None) -> None:
        """While a step waits for its frame, rehearse the step of ``controller_of()`` (the controller driving now)
        on the last state, so that the frame's own step runs on warm caches: its ``rehearsal(state, context)``, where
        it has one (a network's; ``actors.policy.NetworkController.rehearsal``). This is the real-time loop's trick
        alone: no other rig, and no controller's contract, knows of it. None: sleep until each frame."""
        self._controller_of = controller_of

    def _rehearsal(self) -> Callable[[], object] | None:
        controller = self._controller_of() if self._controller_of is not None else None
        make = getattr(controller, "rehearsal", None)
        if make is None:
            return None
        from common.roles import StepContext

        return make(self._estimate[0], StepContext(step=self.steps, waypoint=int(self.waypoint[0])))

    def step(self, command: np.ndarray, *, rehearse: Callable[[], object] | None = None) -> RigStep:
        """Send one command; return with the next valid state (or the episode's end), calling ``rehearse`` (default:
        the rehearsal of :meth:`rehearse_with`'s controller) between polls as the frame comes near (with ``warm_ms``
        > 0)."""
        if self.codes[0] != RUN_CODE:
            raise RigError("rig: the episode has ended; reset the rig first")
        if rehearse is None and self._frames is not None:
            rehearse = self._rehearsal()
        self._send(command)
        verdict, state = self._take(self.ros.lost_frames * self.config.dt, rehearse=rehearse)
        self.steps += 1
        if verdict != "ok":
            self.codes = np.array([FELL_CODE])
            log.info("rig: the ball is lost (not seen for %d frames): the fall", self.ros.lost_frames)
        else:
            self._estimate = state[None].copy()
            self.tracker.update(self._estimate[:, :2])
            if np.linalg.norm(state[:2] - self.layout.goal) < self.config.goal_tolerance_m:
                self.codes = np.array([GOAL_CODE])
            elif self.steps >= self.config.max_steps:
                self.codes = np.array([TIMEOUT_CODE])
        if self.codes[0] != RUN_CODE:
            self._engaged = False
            self.stop_motors()
        return RigStep(self._estimate.copy(), self.waypoint, self.codes.copy(), self.steps)

    @property
    def status(self) -> np.ndarray:
        return STATUS_NAMES[self.codes]

    @property
    def waypoint(self) -> np.ndarray:
        return self.tracker.last_waypoint

    @property
    def true_state(self) -> np.ndarray:
        """(1, 6) the estimate (a physical rig has nothing truer)."""
        return self._estimate

    def true_progress(self, i: int = 0) -> Progress:
        return self.tracker.progress(i)

    def stats(self) -> dict:
        """What the safety checks counted, for a run's summary."""
        return {"refused": dict(self.refused), "unseen": self.unseen, "bad_commands": self.bad_commands,
                "watchdog_stops": self.watchdog_stops, "frames_missed": self.frames_missed,
                "full_collections": self.collector.collections}

    # -- closing ----------------------------------------------------------------------
    def close(self) -> None:
        """Zero velocity first (from then on every command sent is zero), then the watchdog, the subscriptions
        and the node go."""
        if self._closed.is_set():
            return
        self._engaged = False
        self._closed.set()
        try:
            self.stop_motors()
            self._watchdog.join(timeout=1.0)
        finally:
            self.collector.release()
            for entity in (self._states, self._commands):
                try:
                    entity.undeclare()
                except Exception:  # noqa: BLE001 - closing anyway
                    pass
            self.node.close()

    def __enter__(self) -> "RosRig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
