"""How the rig actor meets a physical CyberRunner board over ROS 2 (see :mod:`actors.ros.rig`).

The rig's estimator reports in its own frame and its servo driver takes
moving speeds in the Dynamixel's units. This config says how both map to the
project's frame (board centre at the origin, x and y as in the layout, tilts
alpha and beta in radians) and to the network's two tilt-rate commands
(rad/s):

    position (m)     = sign_xy * (rig position - origin)
    velocity (m/s)   = sign_xy * rig velocity
    tilts (rad)      = sign_tilt * (alpha, beta)
    vel_i (servo)    = clip(command_scale * gain_i * command_i, +-vel_limit)

The defaults are a stock CyberRunner's: upstream's estimator
(``cyberrunner_state_estimation``, ``core/plate_pose.py``) measures the ball
in the maze frame, whose origin is the board's centre (its corner markers sit
at +-C2C/2), with the layout's axes (upstream's training env adds (0.276,
0.231)/2 to reach its corner-origin layout; the project's ``cyberrunner_*``
boards are that layout moved to the centre), so the origin is (0, 0) and the position
signs +1. The tilts' signs are each rig's own (upstream's node publishes
alpha = -angle_y, beta = angle_x of its plate pose): check them in the dry
run.

``command_scale = 0`` is a dry run: the loop, the estimator and the watchdog
run, and the motors are sent zero.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from common.ros.keys import RosNames

RESET_MODES = ("service", "key", "none")


class RigError(RuntimeError):
    """The physical rig cannot go on (no reset answer, no ball seen); the message says what to check."""

DYNAMIXEL_RAD_S_PER_UNIT = 0.229 * 2 * np.pi / 60
"""One unit of a Dynamixel X-series moving speed: 0.229 rev/min, in rad/s."""


@dataclass(frozen=True)
class RosRigConfig(RosNames):
    """The rig's ROS 2 names (those of :class:`~common.ros.keys.RosNames`), frames, command mapping and safety limits."""

    reset: str = "service"
    """Between episodes: ``service`` (call the reset service: the reload mechanism), ``key`` (an operator
    puts the ball back and presses Enter) or ``none`` (wait for the ball to be seen)."""
    reset_max_temp: int = 50
    """The reset request's max_temp (the servo driver's temperature limit, deg C)."""
    reset_timeout_s: float = 30.0
    """How long a reset may take, service reply and ball seen at rest included (s)."""
    settle_frames: int = 30
    """Consecutive frames with the ball seen before an episode starts."""
    origin_x_m: float = 0.0
    """x of the board's centre in the rig's frame (0: the stock estimator measures from the centre; 0.138, half
    the board's 0.276 m, for an estimator that measures from a corner)."""
    origin_y_m: float = 0.0
    """y of the board's centre in the rig's frame (0 for the stock estimator; 0.1155 from a corner)."""
    sign_x: float = 1.0
    """+1 or -1: the project's x axis along (+1) or against (-1) the rig's."""
    sign_y: float = 1.0
    """+1 or -1, for y."""
    sign_alpha: float = 1.0
    """+1 or -1: the project's alpha along or against the rig's."""
    sign_beta: float = 1.0
    """+1 or -1, for beta."""
    gain_1: float = -1.0 / DYNAMIXEL_RAD_S_PER_UNIT
    """vel_1 per rad/s of the alpha-rate command (servo units; the sign says the direction; calibrate on the rig)."""
    gain_2: float = -1.0 / DYNAMIXEL_RAD_S_PER_UNIT
    """vel_2 per rad/s of the beta-rate command."""
    vel_limit: float = 200.0
    """|vel_1| and |vel_2| at most (servo units)."""
    command_scale: float = 1.0
    """Factor on every command sent: 1 drives, 0 is a dry run (the motors get zero)."""
    watchdog_frames: int = 5
    """Zero velocity is sent when no valid state, or no command, has come for this many frames."""
    lost_frames: int = 10
    """The episode ends (the fall) when the ball has not been seen for this many frames."""
    stale_ms: float = 60.0
    """A state older than this when it arrives is refused (its age from the sample's source timestamp)."""
    board_margin_m: float = 0.01
    """A state further than this outside the board is refused."""
    start_tolerance_m: float = 0.03
    """An episode starts only with the ball this near the board's start after the reset; further, the rig
    refuses to drive (the frame is wrong, or the ball is elsewhere)."""
    warm_ms: float = 1.5
    """How long before each frame is due the actor wakes and rehearses its control step on the last state,
    polling for the frame, until it comes or as long past its time, so that the frame's step runs warm
    (:mod:`actors.ros.frame_wait`; up to twice this much of one core per frame). 0 sleeps until the frame."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.reset not in RESET_MODES:
            raise ValueError(f"ros rig: reset {self.reset!r} must be one of {RESET_MODES}")
        for name in ("sign_x", "sign_y", "sign_alpha", "sign_beta"):
            if getattr(self, name) not in (-1.0, 1.0):
                raise ValueError(f"ros rig: {name} must be +1 or -1, got {getattr(self, name)}")
        if not 0.0 <= self.command_scale <= 1.0:
            raise ValueError(f"ros rig: command_scale {self.command_scale} must lie in [0, 1] (0: dry run)")
        if not (np.isfinite(self.gain_1) and np.isfinite(self.gain_2)) or self.gain_1 == 0 or self.gain_2 == 0:
            raise ValueError("ros rig: gain_1 and gain_2 must be finite and non-zero (servo units per rad/s)")
        if self.vel_limit <= 0:
            raise ValueError(f"ros rig: vel_limit must be > 0, got {self.vel_limit}")
        for name in ("settle_frames", "watchdog_frames", "lost_frames"):
            if getattr(self, name) < 1:
                raise ValueError(f"ros rig: {name} must be at least 1, got {getattr(self, name)}")
        if not 0.0 <= self.warm_ms < 15.0:
            raise ValueError(f"ros rig: warm_ms {self.warm_ms} must lie in [0, 15) ms (0: sleep until each frame)")
        if self.stale_ms <= 0 or self.reset_timeout_s <= 0 or self.start_tolerance_m <= 0:
            raise ValueError("ros rig: stale_ms, reset_timeout_s and start_tolerance_m must be > 0")

    @property
    def names(self) -> RosNames:
        """The names alone (what a recorder or a replay needs)."""
        return RosNames(**{f.name: getattr(self, f.name) for f in dataclasses.fields(RosNames)})

    @property
    def origin(self) -> np.ndarray:
        return np.array([self.origin_x_m, self.origin_y_m])

    @property
    def state_signs(self) -> np.ndarray:
        """(6,) signs of x, y, vx, vy, alpha, beta."""
        return np.array([self.sign_x, self.sign_y, self.sign_x, self.sign_y, self.sign_alpha, self.sign_beta])

    @property
    def gains(self) -> np.ndarray:
        return np.array([self.gain_1, self.gain_2])

    def to_project(self, rig_state: np.ndarray) -> np.ndarray:
        """The project's (6,) state from the rig's (x_b, y_b, x_b_dot, y_b_dot, alpha, beta)."""
        s = np.asarray(rig_state, dtype=float).copy()
        s[:2] -= self.origin
        return s * self.state_signs

    def to_rig(self, state: np.ndarray) -> np.ndarray:
        """The rig's state from the project's (what the fake rig publishes)."""
        s = np.asarray(state, dtype=float) * self.state_signs
        s[:2] += self.origin
        return s

    def velocities(self, command: np.ndarray) -> np.ndarray:
        """(vel_1, vel_2) for a (2,) tilt-rate command (rad/s), scaled and clipped."""
        return np.clip(self.command_scale * self.gains * np.asarray(command, dtype=float), -self.vel_limit, self.vel_limit)

    def command_of(self, velocities: np.ndarray) -> np.ndarray:
        """The tilt-rate command (rad/s) that (vel_1, vel_2) carry (what the fake rig applies)."""
        return np.asarray(velocities, dtype=float) / self.gains
