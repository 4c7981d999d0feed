"""The rig's true parameters, which the planner, the filter and the network never get.

A real rig differs from the model its controllers are built with: the ball
rolls with some other resistance and damping, the tilt moves it with some
other effective gain (a ball in a groove, a softer surface), the actuators lag
by other time constants, the tilt sensor's zero is off by a calibration
offset and the servos have some backlash. :func:`draw_truth` draws all of
them per episode and per ball from the ranges of :class:`RigConfig`'s
``mismatch_*``, ``tilt_offset_deg`` and ``backlash_deg`` fields, from its own
seeded generator; the result holds the true ball model as a
:class:`PlateModel` (per ball: its fields are ``(n, 1)`` arrays), fed to the
same :mod:`common.dynamics` functions as the nominal one.

With every spread at zero the truth *is* the nominal model (the same object,
floats, no arrays), so the nominal rig computes exactly what it did before.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from actors.sim.config import RigConfig
from common.dynamics import PlateModel

TRUTH_STREAM = 0x7EA1
"""Tag mixed with the episode seed for the truth's own generator (kept apart from the noise stream)."""


@dataclass(frozen=True, eq=False)
class Truth:
    """True parameters of ``n`` balls' rigs for one episode."""

    model: PlateModel
    """True ball model; ``damping``, ``rolling_resistance`` and ``rolling_factor`` are (n, 1)
    arrays when drawn, the nominal floats otherwise."""
    lag_s: np.ndarray
    """True actuator time constants (s): (2,) when nominal, (n, 2) when drawn."""
    tilt_offset: np.ndarray | None
    """(n, 2) lean of the board beyond the tilt the sensor reads (rad); None when there is none."""
    backlash: np.ndarray | None
    """(n, 2) total servo play (rad); None when there is none."""

    @property
    def nominal(self) -> bool:
        """Whether nothing was drawn (the nominal rig)."""
        return self.lag_s.ndim == 1 and self.tilt_offset is None and self.backlash is None and not _per_ball(self.model)

    def max_gain(self) -> float:
        """Largest true acceleration per unit sin(tilt) over the balls (m/s^2)."""
        return float(np.max(self.model.gain))

    def ball_model(self, i: int = 0) -> PlateModel:
        """Ball ``i``'s true model with float fields, as a planner is built with (the nominal model itself when
        nothing was drawn)."""
        model = self.model
        if not _per_ball(model):
            return model
        return dataclasses.replace(model, **{f: float(getattr(model, f)[i, 0]) for f in _DRAWN})

    def ball_lean(self, i: int = 0) -> np.ndarray:
        """Ball ``i``'s (2,) lean of the board beyond the sensed tilt (rad; zeros when there is none)."""
        return np.zeros(2) if self.tilt_offset is None else self.tilt_offset[i].astype(float)

    def subset(self, index) -> "Truth":
        """The truth of balls ``index`` (for a step over the balls still running)."""
        model = self.model
        if _per_ball(model):
            model = dataclasses.replace(model, **{f: getattr(model, f)[index] for f in _DRAWN})
        return Truth(
            model=model,
            lag_s=self.lag_s if self.lag_s.ndim == 1 else self.lag_s[index],
            tilt_offset=None if self.tilt_offset is None else self.tilt_offset[index],
            backlash=None if self.backlash is None else self.backlash[index],
        )


_DRAWN = ("damping", "rolling_resistance", "rolling_factor")


def _per_ball(model: PlateModel) -> bool:
    return isinstance(model.damping, np.ndarray)


def nominal_truth(config: RigConfig) -> Truth:
    """The truth of a rig without mismatch: the config's own model and lags."""
    return Truth(model=config.model, lag_s=np.array([config.lag_alpha_s, config.lag_beta_s]), tilt_offset=None, backlash=None)


def has_mismatch(config: RigConfig) -> bool:
    """Whether ``config`` asks for any true parameter to differ from nominal."""
    c = config
    return any(v > 0 for v in (c.mismatch_damping, c.mismatch_rolling_resistance, c.mismatch_gain, c.mismatch_lag,
                               c.tilt_offset_deg, c.backlash_deg))


def truth_rng(seed: int) -> np.random.Generator:
    """The generator of an episode's true parameters (seeded; independent of the noise stream)."""
    return np.random.default_rng([int(seed), TRUTH_STREAM])


def draw_truth(config: RigConfig, n: int, rng: np.random.Generator) -> Truth:
    """True parameters of ``n`` balls, each drawn uniformly in its documented range.

    Draws happen in a fixed order whatever is zero, so setting one knob does not
    change the draws of another.
    """
    if not has_mismatch(config):
        return nominal_truth(config)
    c, m = config, config.model

    def around(nominal, spread, shape):
        return nominal * (1.0 + spread * rng.uniform(-1.0, 1.0, shape))

    damping = around(m.damping, c.mismatch_damping, (n, 1))
    resistance = around(m.rolling_resistance, c.mismatch_rolling_resistance, (n, 1))
    factor = around(m.rolling_factor, c.mismatch_gain, (n, 1))
    lag = around(np.array([c.lag_alpha_s, c.lag_beta_s]), c.mismatch_lag, (n, 2))
    offset = np.radians(c.tilt_offset_deg) * rng.uniform(-1.0, 1.0, (n, 2))
    play = np.radians(c.backlash_deg) * rng.uniform(0.5, 1.0, (n, 2))
    model = dataclasses.replace(m, damping=damping, rolling_resistance=resistance, rolling_factor=factor)
    return Truth(
        model=model,
        lag_s=lag,
        tilt_offset=offset if c.tilt_offset_deg > 0 else None,
        backlash=play if c.backlash_deg > 0 else None,
    )
