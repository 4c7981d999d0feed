"""Settings of the simulated rig.

The defaults are the ``nominal`` rig: the measured figures of real BRIO
testbenches (``../shared/reference/README.md``) with every realism knob of
issue 9 at zero, which is the simulator as it was before them. The ``real``
preset (:mod:`actors.sim.presets`) sets those knobs to the values that make the
simulator about as hard as the real rig, each with its source.

``model`` is the *nominal* ball model: what the planner, the filter and the
baseline are built with. The rig's true parameters differ from it by the
``mismatch_*`` spreads, drawn per episode (:mod:`actors.sim.mismatch`), and are
never part of the config."""
from __future__ import annotations

from dataclasses import dataclass, field

from common.dynamics import PlateModel


@dataclass(frozen=True)
class RigConfig:
    """Simulated labyrinth rig: timing, actuators, contacts, surface, sensing, episodes."""

    model: PlateModel = field(default_factory=PlateModel)
    """Ball-on-plate physics shared with the MPC (tilt limits live here too)."""
    control_hz: float = 55.0
    """Control and camera rate (Hz)."""
    substeps: int = 10
    """Physics sub-steps per control step (10 at 55 Hz is 550 Hz)."""
    lag_alpha_s: float = 0.018
    """First-order time constant of the alpha tilt actuator (s)."""
    lag_beta_s: float = 0.038
    """First-order time constant of the beta tilt actuator (s)."""
    restitution: float = 0.4
    """Coefficient of restitution of ball-wall collisions (0 to 1)."""
    wall_friction: float = 0.0
    """Coulomb friction coefficient of the ball sliding along a wall or the border: each contact
    impulse slows the tangential velocity by up to this times the normal impulse (0: kept unchanged)."""
    mismatch_damping: float = 0.0
    """Relative half-width of the per-episode uniform draw of the true viscous damping around
    ``model.damping`` (0.4: between 0.6 and 1.4 times nominal; 0: nominal)."""
    mismatch_rolling_resistance: float = 0.0
    """Relative half-width of the true rolling-resistance draw around ``model.rolling_resistance``."""
    mismatch_gain: float = 0.0
    """Relative half-width of the true effective tilt gain (``model.rolling_factor``) draw."""
    mismatch_lag: float = 0.0
    """Relative half-width of the true actuator lag draws, per axis, around ``lag_alpha_s``/``lag_beta_s``."""
    tilt_offset_deg: float = 0.0
    """Largest per-axis tilt calibration offset (degrees): the board leans this much (drawn per
    episode and axis, uniform in +-) more than its tilt sensor reads."""
    backlash_deg: float = 0.0
    """Largest servo backlash (total play, degrees): drawn per episode and axis uniformly between half
    of it and all of it; the board follows the servo only once the play is taken up."""
    surface_deg: float = 0.15
    """RMS slope of the surface irregularities (degrees); 0 gives a flat board."""
    surface_wavelength_m: float = 0.04
    """Typical wavelength of the surface irregularities (m)."""
    surface_seed: int = 7
    """Seed of the surface height field (a property of the board, fixed across episodes)."""
    surface_from_board: bool = False
    """Mix a digest of the board's geometry into the surface seed, so that each board has its own
    irregularities (false: ``surface_seed`` alone, the same field on every board)."""
    surface_dents: int = 0
    """Number of local dents and ridges (Gaussian bumps of either sign) placed on the board."""
    surface_dent_deg: float = 0.0
    """Largest slope of a dent or ridge (degrees, at one radius from its centre); each draws 0.5 to 1 of it."""
    surface_dent_radius_m: float = 0.01
    """Radius (standard deviation) of a dent or ridge (m)."""
    position_noise_m: float = 0.001
    """Standard deviation of the camera's position measurement (m)."""
    tilt_noise_deg: float = 0.25
    """Standard deviation of the tilt measurement (degrees)."""
    tilt_latency_s: float = 0.0
    """Latency of the tilt measurement (s, at most one control period); the filter assumes none."""
    latency_frames: int = 1
    """Camera latency in frames (0 or 1)."""
    camera_jitter_s: float = 0.0
    """Standard deviation of the camera latency around ``latency_frames`` periods (s), drawn per frame
    and ball, clipped to half a period; the filter assumes the nominal latency."""
    frame_drop_prob: float = 0.0
    """Probability that a camera frame is lost (for every ball of a batch at once); the filter
    predicts through it with the tilt measurement alone."""
    start_noise_m: float = 0.002
    """Standard deviation of the ball's start position around the first waypoint (m)."""
    goal_tolerance_m: float = 0.01
    """Distance from the last waypoint that counts as reaching the goal (m)."""
    timeout_s: float = 90.0
    """Episode length limit (s)."""

    @property
    def dt(self) -> float:
        """Control period (s)."""
        return 1.0 / self.control_hz

    @property
    def max_steps(self) -> int:
        """Control steps before a timeout."""
        return int(round(self.timeout_s * self.control_hz))

    def __post_init__(self) -> None:
        if self.control_hz * self.substeps < 500:
            raise ValueError(
                f"rig: physics runs at {self.control_hz * self.substeps:.0f} Hz; raise substeps so that "
                "control_hz * substeps >= 500"
            )
        if not 0.0 <= self.restitution <= 1.0:
            raise ValueError(f"rig: restitution {self.restitution} must lie in [0, 1]")
        if self.latency_frames not in (0, 1):
            raise ValueError(f"rig: latency_frames {self.latency_frames} must be 0 or 1")
        for name in ("surface_deg", "position_noise_m", "tilt_noise_deg", "start_noise_m", "lag_alpha_s", "lag_beta_s",
                     "wall_friction", "tilt_offset_deg", "backlash_deg", "surface_dents", "surface_dent_deg",
                     "tilt_latency_s", "camera_jitter_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"rig: {name} must be >= 0, got {getattr(self, name)}")
        for name in ("mismatch_damping", "mismatch_rolling_resistance", "mismatch_gain", "mismatch_lag"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(
                    f"rig: {name} {getattr(self, name)} must lie in [0, 1): it is the relative half-width of a draw "
                    "around the nominal value, which must stay positive"
                )
        if self.surface_dent_radius_m <= 0:
            raise ValueError(f"rig: surface_dent_radius_m must be > 0, got {self.surface_dent_radius_m}")
        if self.tilt_latency_s > self.dt:
            raise ValueError(
                f"rig: tilt_latency_s {self.tilt_latency_s} exceeds one control period ({self.dt:.4f} s); "
                "the tilt sensor interpolates within the last period only"
            )
        if not 0.0 <= self.frame_drop_prob < 1.0:
            raise ValueError(f"rig: frame_drop_prob {self.frame_drop_prob} must lie in [0, 1)")
        if not 0 < self.timeout_s < float("inf"):
            raise ValueError(f"rig: timeout_s must be a positive number of seconds, got {self.timeout_s}")
        if not self.goal_tolerance_m > 0:
            raise ValueError(f"rig: goal_tolerance_m must be > 0 (metres from the last waypoint), got {self.goal_tolerance_m}")
