"""Settings of the simulated rig. Defaults follow the measured figures of real
BRIO testbenches (``../shared/reference/README.md``)."""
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
    surface_deg: float = 0.15
    """RMS slope of the surface irregularities (degrees); 0 gives a flat board."""
    surface_wavelength_m: float = 0.04
    """Typical wavelength of the surface irregularities (m)."""
    surface_seed: int = 7
    """Seed of the surface height field (a property of the board, fixed across episodes)."""
    position_noise_m: float = 0.001
    """Standard deviation of the camera's position measurement (m)."""
    tilt_noise_deg: float = 0.25
    """Standard deviation of the tilt measurement (degrees)."""
    latency_frames: int = 1
    """Camera latency in frames (0 or 1)."""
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
        for name in ("surface_deg", "position_noise_m", "tilt_noise_deg", "start_noise_m", "lag_alpha_s", "lag_beta_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"rig: {name} must be >= 0, got {getattr(self, name)}")
        if not 0 < self.timeout_s < float("inf"):
            raise ValueError(f"rig: timeout_s must be a positive number of seconds, got {self.timeout_s}")
        if not self.goal_tolerance_m > 0:
            raise ValueError(f"rig: goal_tolerance_m must be > 0 (metres from the last waypoint), got {self.goal_tolerance_m}")
