"""Surface irregularities: a smooth random height field, and local dents and ridges.

The smooth part (:class:`HeightField`) is a sum of plane waves with random
directions, phases and wavelengths around a typical one, scaled so that the
RMS slope equals the configured amplitude. The local part (:class:`Dents`) is
a few Gaussian bumps of either sign, as a worn or warped board has. Their
gradient enters the ball model as a slope term.

A board's irregularities are a property of the board: the same in every
episode. With ``surface_from_board`` the seed mixes in a digest of the board's
geometry (:func:`board_digest`), so that each board has its own field; without
it (the nominal rig) every board gets the field of ``surface_seed`` alone.
"""
from __future__ import annotations

import hashlib
import math

import numpy as np

from actors.sim.config import RigConfig
from common.layout import Layout


class HeightField:
    """h(x, y) = sum_i a_i sin(k_i . p + phi_i); :meth:`slope` returns grad h."""

    def __init__(self, rms_slope_rad: float, wavelength_m: float, seed, components: int = 16):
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

    def height(self, points: np.ndarray) -> np.ndarray:
        """Surface height at (n, 2) points (m): what ``labyrinth show --surface`` draws."""
        return np.sin(points @ self.wavevectors.T + self.phase) @ self.amplitude

    def slope(self, points: np.ndarray) -> np.ndarray:
        """(n, 2) gradient of the height at the points (rad, small-angle)."""
        if self.flat:
            return np.zeros_like(points)
        return np.cos(points @ self.wavevectors.T + self.phase) @ self._grad_weights


class Dents:
    """Gaussian bumps h_i(p) = a_i exp(-|p - c_i|^2 / (2 r^2)), dents (a < 0) and ridges (a > 0).

    A bump's steepest slope, at one radius from its centre, is ``|a_i| / r * exp(-1/2)``;
    each bump draws it uniformly between half of ``max_slope_rad`` and all of it.
    """

    def __init__(self, count: int, max_slope_rad: float, radius_m: float, half_extent: np.ndarray, seed):
        rng = np.random.default_rng(seed)
        self.centres = rng.uniform(-half_extent, half_extent, (count, 2))
        sign = rng.choice([-1.0, 1.0], count)
        steepest = max_slope_rad * rng.uniform(0.5, 1.0, count)
        self.amplitude = sign * steepest * radius_m * math.exp(0.5)
        self.radius = radius_m
        self.flat = count == 0 or max_slope_rad == 0.0
        self.max_slope = self._max_slope(half_extent) if not self.flat else 0.0
        """Upper bound of the slope magnitude on either axis (sampled on a 1 mm grid, with a margin)."""

    def _bumps(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = points[:, None, :] - self.centres  # (n, k, 2)
        h = np.exp((d * d).sum(axis=2) * (-0.5 / self.radius**2)) * self.amplitude  # (n, k)
        return d, h

    def height(self, points: np.ndarray) -> np.ndarray:
        """Height of the bumps at (n, 2) points (m)."""
        return self._bumps(points)[1].sum(axis=1)

    def slope(self, points: np.ndarray) -> np.ndarray:
        """(n, 2) gradient of the bumps' height at the points (rad, small-angle)."""
        d, h = self._bumps(points)
        return (h[:, :, None] * d).sum(axis=1) * (-1.0 / self.radius**2)

    def _max_slope(self, half_extent: np.ndarray) -> float:
        xs = np.arange(-half_extent[0], half_extent[0], 1e-3)
        ys = np.arange(-half_extent[1], half_extent[1], 1e-3)
        grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
        steepest = max((float(np.abs(self.slope(chunk)).max()) for chunk in np.array_split(grid, 16)), default=0.0)
        return 1.05 * steepest + 1e-4


class Surface:
    """A board's irregularities: the smooth field plus the dents; what the physics asks of them."""

    def __init__(self, waves: HeightField, dents: Dents | None):
        self.waves = waves
        self.dents = dents if dents is not None and not dents.flat else None
        self.flat = waves.flat and self.dents is None
        self.max_slope = waves.max_slope + (self.dents.max_slope if self.dents is not None else 0.0)
        """Upper bound of the slope magnitude on either axis (rad)."""

    def height(self, points: np.ndarray) -> np.ndarray:
        """Surface height at (n, 2) points (m)."""
        h = self.waves.height(points)
        return h if self.dents is None else h + self.dents.height(points)

    def slope(self, points: np.ndarray) -> np.ndarray:
        """(n, 2) gradient of the height at the points (rad, small-angle)."""
        if self.dents is None:
            return self.waves.slope(points)
        s = self.dents.slope(points)
        return s if self.waves.flat else s + self.waves.slope(points)


def board_digest(layout: Layout) -> int:
    """A 64-bit digest of the board's geometry (sizes, walls, holes, path; to the micrometre, not its name)."""
    parts = [np.array([layout.width, layout.height, layout.ball_radius, layout.hole_radius, layout.wall_half_thickness]),
             layout.walls_h, layout.walls_v, layout.holes, layout.waypoints]
    digest = hashlib.sha256()
    for p in parts:
        digest.update(np.round(np.asarray(p, dtype=float) * 1e6).astype(np.int64).tobytes())
        digest.update(b"|")
    return int.from_bytes(digest.digest()[:8], "little")


def surface_seeds(layout: Layout, config: RigConfig) -> tuple:
    """Seeds of the smooth field and of the dents for ``layout`` under ``config``."""
    if not config.surface_from_board:
        return config.surface_seed, [config.surface_seed, 1]
    digest = board_digest(layout)
    return [config.surface_seed, digest], [config.surface_seed, digest, 1]


def build_surface(layout: Layout, config: RigConfig) -> Surface:
    """The irregularities of ``layout``'s board as ``config`` sets them."""
    wave_seed, dent_seed = surface_seeds(layout, config)
    waves = HeightField(math.radians(config.surface_deg), config.surface_wavelength_m, wave_seed)
    dents = None
    if config.surface_dents > 0 and config.surface_dent_deg > 0:
        dents = Dents(config.surface_dents, math.radians(config.surface_dent_deg), config.surface_dent_radius_m,
                      layout.half_extent, dent_seed)
    return Surface(waves, dents)
