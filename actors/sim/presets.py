"""Named rig presets: ``nominal`` (the simulator before issue 9) and ``real``.

``real`` is the default of every command that closes a loop on the rig. Each
of its values says where it comes from (:data:`REAL_SOURCES`): a measured or
published figure, or an engineering estimate of one ("source: ..."), or
"calibrated: ..." with the calibration run that set it. The target of the
calibration (issue 9): on ``cyberrunner_hard``, the MPC with the real rig's
46 +- 32 ms expert emulated should land where the real rig did, 20 % success
and 61.5 % average distance (10-35 % and 45-80 % over 15 runs).

Flags and ``--rig-config`` files override single fields over the preset.
"""
from __future__ import annotations

from actors.sim.config import RigConfig

NOMINAL = RigConfig()
"""Every realism knob at zero: the rig, surface and sensing of commit b32da96, bit for bit."""

_CALIBRATION = (
    "calibrated: tools/calibrate_rig.py --seeds 1000:1092 --setting '{\"surface_deg\": 0.39, \"surface_dent_deg\": 0.585}' "
    "(cyberrunner_hard, MPC with the real rig's 46,32 ms latency emulated): 33.7 % success, 59.1 % distance over the "
    "92 tuning seeds (docs/rig.md, 2026-12-17; 0.33 deg gave 39.1 % and 60.1 % once the emulated latency stopped "
    "adding this machine's solve time)"
)

REAL_VALUES: dict[str, object] = {
    "mismatch_damping": 0.4,
    "mismatch_rolling_resistance": 0.5,
    "mismatch_gain": 0.08,
    "mismatch_lag": 0.25,
    "tilt_offset_deg": 0.2,
    "backlash_deg": 0.1,
    "wall_friction": 0.3,
    "surface_from_board": True,
    "surface_deg": 0.39,
    "surface_dents": 12,
    "surface_dent_deg": 0.585,
    "surface_dent_radius_m": 0.012,
    "tilt_latency_s": 0.004,
    "camera_jitter_s": 0.002,
    "frame_drop_prob": 0.02,
}
"""The ``real`` preset's values over the nominal defaults."""

REAL_SOURCES: dict[str, str] = {
    "mismatch_damping": "source: estimate; the viscous damping of a steel ball on a wooden board is poorly known, "
    "+-40 % around 0.25 1/s covers the identifications of such rigs",
    "mismatch_rolling_resistance": "source: estimate; steel rolling on lacquered wood, 0.001-0.003 (+-50 % around 0.002)",
    "mismatch_gain": "source: estimate; the 5/7 of a solid sphere rolling without slip is changed by slip and by "
    "the ball's contact on a lacquered, slightly soft surface, a few per cent",
    "mismatch_lag": "source: reference README, actuator lags 18 ms and 38 ms identified on one rig; +-25 % between "
    "rigs, servos and loads",
    "tilt_offset_deg": "source: estimate; the residual zero error of a tilt calibration, a few tenths of a degree",
    "backlash_deg": "source: estimate; play of hobby-servo gears and linkage seen at the board, about 0.1 degrees",
    "wall_friction": "source: sliding friction of steel on wood, 0.2-0.4",
    "surface_from_board": "source: issue 9; each board has its own irregularities",
    "surface_deg": _CALIBRATION,
    "surface_dents": "source: estimate; a used board's visible dents and warps at joints and screw holes, about a dozen",
    "surface_dent_deg": _CALIBRATION + "; kept at about 1.5 x surface_deg",
    "surface_dent_radius_m": "source: estimate; dents and warps about two ball radii across",
    "tilt_latency_s": "source: estimate; the servo angle is read back over the servo bus, some milliseconds late",
    "camera_jitter_s": "source: estimate; exposure-to-timestamp jitter of a USB camera at 55 Hz, about 2 ms",
    "frame_drop_prob": "source: estimate; frames lost by the camera or the ball tracking, about 1 in 50",
}
"""Where each value of :data:`REAL_VALUES` comes from."""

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
