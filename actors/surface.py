"""Surface irregularities: a smooth, seeded random height field.

The height is a sum of plane waves with random directions, phases and
wavelengths around a typical one, scaled so that the RMS slope equals the
configured amplitude. Its gradient enters the ball model as a slope term.
"""
from __future__ import annotations

import numpy as np


class HeightField:
    """h(x, y) = sum_i a_i sin(k_i . p + phi_i); :meth:`slope` returns grad h."""

    def __init__(self, rms_slope_rad: float, wavelength_m: float, seed: int, components: int = 16):
        rng = np.random.default_rng(seed)
        angle = rng.uniform(0, 2 * np.pi, components)
        wavelength = wavelength_m * rng.uniform(0.6, 1.6, components)
        k = 2 * np.pi / wavelength
        self.wavevectors = np.stack([k * np.cos(angle), k * np.sin(angle)], axis=1)  # (c, 2)
        self.phase = rng.uniform(0, 2 * np.pi, components)
        # Each component contributes mean squared slope |k a|^2 / 2; spread it evenly
        # over the components and split it over the two axes, so each axis sees the RMS.
        self.amplitude = np.full(components, rms_slope_rad) * np.sqrt(4.0 / components) / k
        self.flat = rms_slope_rad == 0.0
        self._grad_weights = self.amplitude[:, None] * self.wavevectors  # (c, 2)
        self.max_slope = float(np.abs(self._grad_weights).sum(axis=0).max())
        """Upper bound of the slope magnitude on either axis."""

    def slope(self, points: np.ndarray) -> np.ndarray:
        """(n, 2) gradient of the height at the points (rad, small-angle)."""
        if self.flat:
            return np.zeros_like(points)
        return np.cos(points @ self.wavevectors.T + self.phase) @ self._grad_weights
