"""Named rig presets: ``nominal`` (the simulator before issue 9) and ``real``.

``real`` is the default of every command that closes a loop on the rig. Each
of its values below says where it comes from: a measured or published figure
(source), or "calibrated" with the calibration run that set it (issue 9: the
MPC with the real rig's 46 +- 32 ms expert on ``cyberrunner_hard`` should
land where the real rig did, 20 % success and 61.5 % average distance).
Flags and ``--rig-config`` files override single fields over the preset.
"""
from __future__ import annotations

from actors.rig_config import RigConfig

NOMINAL = RigConfig()
"""Every realism knob at zero: the rig, surface and sensing of commit b32da96, bit for bit."""

REAL_VALUES: dict[str, object] = {
    # Model mismatch: the true parameters the planner, filter and network never get.
    "mismatch_damping": 0.4,
    # source: viscous damping of a steel ball on a wooden board is poorly known; +-40 % covers
    # the published identifications of such rigs (0.15-0.35 1/s)
    "mismatch_rolling_resistance": 0.5,
    # source: rolling resistance of steel on painted wood, 0.001-0.003 (+-50 % around 0.002)
    "mismatch_gain": 0.08,
    # source: the 5/7 of a solid sphere rolling without slipping is lowered by the ball's
    # groove contact and slip on a real board; +-8 %
    "mismatch_lag": 0.25,
    # source: identified actuator lags of 18 ms and 38 ms, with +-25 % between rigs and loads
    "tilt_offset_deg": 0.2,
    # source: residual error of the tilt sensor's zero after a calibration, about 0.2 degrees
    "backlash_deg": 0.1,
    # source: play of hobby-grade servo gearing plus linkage, 0.05-0.1 degrees at the board
    # Contacts.
    "wall_friction": 0.3,
    # source: sliding friction of steel on wood, 0.2-0.4
    # Surface: each board its own irregularities, plus local dents and ridges.
    "surface_from_board": True,
    "surface_deg": 0.4,
    # calibrated (see actors/presets.py's CALIBRATION note below)
    "surface_dents": 12,
    # source: a board's visible dents and warps at its joints and screw holes, about a dozen
    "surface_dent_deg": 0.6,
    # calibrated together with surface_deg
    "surface_dent_radius_m": 0.012,
    # source: dents and warps about a ball's width across (12 mm)
    # Sensing.
    "tilt_latency_s": 0.008,
    # source: servo position read back over the bus about half a period after it is sampled
    "camera_jitter_s": 0.002,
    # source: exposure-to-timestamp jitter of a USB camera at 55 Hz, about 2 ms
    "frame_drop_prob": 0.02,
    # source: frames lost by the camera and the tracking, about 1 in 50
}
"""The ``real`` preset's values over the nominal defaults, each with its source (comment below it)."""

REAL = RigConfig(**REAL_VALUES)
"""The simulated rig about as hard as the real one (the default of ``sim``, ``collect``, ``run``)."""

PRESETS: dict[str, RigConfig] = {"nominal": NOMINAL, "real": REAL}
DEFAULT = "real"


def preset(name: str) -> RigConfig:
    """The preset called ``name``, or a ValueError naming the known ones."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"rig: unknown preset {name!r}; choose one of {sorted(PRESETS)}") from None
