"""The offline dataset method: a tube of states around one successful expert run.

From the state estimates of a recorded run (``labyrinth sim --controller mpc
--record``) to the states the expert labels, one small function per step::

    path = resample(smooth(run, window), spacing)          # 1. and 2.
    normal = normals(path[:, :2])
    bounds = tube_bounds(path, normal, half_width, ...)    # 3. and 4.
    tube = fill_tube(bounds, across)                       # 5.
    states = noisy_copies(tube, copies, delta, rng, ...)   # 6.

1. **Smooth** every state component with a centred moving average of
   ``window`` samples and drop the first and last ``window / 2`` samples.
2. **Resample** to ``spacing`` metres of arc length along the smoothed path.
   A point between two samples is their mean weighted by where it lies (at
   the half-way point exactly the mean of its two neighbours).
3. **Bounds** lie ``tube_radii`` ball radii either side of the smoothed path,
   along its normal.
4. **Steer back**: at each bound the velocity gets the normal towards the
   path times ``velocity_weight`` added, the tilt the same times
   ``tilt_weight`` (a positive tilt rolls the ball towards +x or +y, so a tilt
   along the inward normal pushes the ball back).
5. **Fill** the tube: ``across`` states from one bound to the other, each
   linearly between the two bound states (position, velocity and tilt).
6. **Noisy copies**: ``copies`` copies of each state with uniform noise on
   velocity and tilt, per component. ``Delta`` is the run's largest |value| of
   that component; the noise spans ``noise_span * Delta`` and is centred on the
   value, except near the ends, where the range is shifted so that the noisy
   value stays in ``[-Delta, Delta]`` (the method's noise with adaptive range).
   With ``correlated`` the velocity and the tilt noise of one axis come from
   one draw (the same quantile of their ranges): a ball tilted towards +x is
   also moving towards +x (the method's proposed future work).

States are numbered along the path: state id ``(point * across + k) * copies
+ j`` for path point ``point``, place ``k`` across the tube (0 at the left
bound) and copy ``j``. Each carries the last waypoint reached at its path
point, tracked along the smoothed path (the context the expert needs).
``drop_in_holes`` (not part of the method) leaves out the tube states whose
ball is inside a hole, with their copies; the rest keep that order.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.dynamics import NX
from common.geometry import BoardGeometry, PathTracker
from common.layout import Layout


@dataclass(frozen=True)
class AugmentConfig:
    """The parameters of the dataset method (defaults: the method's own values)."""

    window: int = 50
    """Samples of the centred moving average (step 1); half of it is dropped at each end."""
    spacing_mm: float = 1.0
    """Arc length between resampled path points (step 2), millimetres."""
    tube_radii: float = 1.7
    """Half-width of the tube in ball radii, along the path's normal (step 3)."""
    velocity_weight: float = 0.02
    """Speed (m/s) towards the path added to the velocity at the bounds (step 4)."""
    tilt_weight_deg: float = 0.5
    """Tilt (degrees) towards the path added at the bounds (step 4)."""
    across: int = 13
    """States from one bound to the other, both included (step 5; odd keeps the path itself)."""
    copies: int = 50
    """Noisy copies of every tube state (step 6)."""
    noise_span: float = 1.0
    """Width of the uniform noise range, in units of Delta, the run's largest |value| (step 6)."""
    correlated: bool = False
    """Draw each axis's velocity noise and tilt noise from one uniform draw (step 6)."""
    drop_in_holes: bool = False
    """Leave out tube states whose ball centre lies inside a hole (a ball the rig has lost); not the method's."""
    seed: int = 0
    """Seed of the noise."""

    def __post_init__(self) -> None:
        if self.window < 2 or self.window % 2:
            raise ValueError(f"augment: window must be an even number of samples >= 2, got {self.window}")
        for name in ("spacing_mm", "tube_radii", "noise_span"):
            if not getattr(self, name) > 0:
                raise ValueError(f"augment: {name} must be positive, got {getattr(self, name)}")
        for name in ("velocity_weight", "tilt_weight_deg"):
            if getattr(self, name) < 0:
                raise ValueError(f"augment: {name} must be >= 0, got {getattr(self, name)}")
        if self.across < 2:
            raise ValueError(f"augment: across must be at least 2 (the two bounds), got {self.across}")
        if self.copies < 1:
            raise ValueError(f"augment: copies must be at least 1, got {self.copies}")
        if self.noise_span > 2:
            raise ValueError(f"augment: noise_span {self.noise_span} is wider than [-Delta, Delta]; use at most 2")
        if self.seed < 0:
            raise ValueError(f"augment: seed must be >= 0, got {self.seed}")


@dataclass(frozen=True, eq=False)
class Tube:
    """The augmented states, numbered along the path."""

    states: np.ndarray
    """(n, 6) float32 states (x, y, vx, vy, alpha, beta), in state-id order."""
    waypoints: np.ndarray
    """(n,) int32 last waypoint reached at each state's path point."""
    path: np.ndarray
    """(n,) int32 the state's path point."""
    nominal: np.ndarray
    """(points, 6) the smoothed, resampled run: the tube's centre line."""
    bounds: np.ndarray
    """(points, 2, 6) the left and right bound states before the noise."""
    delta: np.ndarray
    """(4,) the noise scales Delta of vx, vy, alpha, beta."""

    @property
    def path_points(self) -> int:
        return len(self.nominal)


class AugmentError(ValueError):
    """A run the method cannot use; the message says why and what to do."""


# -- the steps -----------------------------------------------------------------
def smooth(samples: np.ndarray, window: int) -> np.ndarray:
    """Step 1: centred moving average of ``window`` samples, the first and last ``window / 2`` dropped.

    Output row ``i`` is the mean of input rows ``[i, i + window)``, which is
    centred on input row ``i + window / 2``; there are ``len - window`` of them.
    """
    samples = np.asarray(samples, dtype=float)
    if len(samples) <= window:
        raise AugmentError(f"augment: the run has {len(samples)} samples, fewer than the smoothing window of {window} "
                           "plus one; record a longer run or pass a smaller --window")
    total = np.concatenate([np.zeros((1, samples.shape[1])), np.cumsum(samples, axis=0)])
    return (total[window:-1] - total[:-window - 1]) / window


def resample(points: np.ndarray, spacing: float) -> np.ndarray:
    """Step 2: rows at every ``spacing`` metres of arc length of the positions (columns 0, 1).

    Every column is interpolated linearly between the two neighbouring
    samples; repeated positions (a ball at rest) add no arc length.
    """
    points = np.asarray(points, dtype=float)
    step = np.linalg.norm(np.diff(points[:, :2], axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(step)])
    if arc[-1] < spacing:
        raise AugmentError(f"augment: the smoothed run covers {arc[-1] * 1e3:.1f} mm, less than one spacing "
                           f"of {spacing * 1e3:g} mm; is it a run that moved?")
    keep = np.concatenate([[True], step > 0])  # interpolation needs increasing arc lengths
    arc, points = arc[keep], points[keep]
    targets = np.arange(0.0, arc[-1] + 1e-12, spacing)
    return np.stack([np.interp(targets, arc, points[:, c]) for c in range(points.shape[1])], axis=1)


def normals(positions: np.ndarray) -> np.ndarray:
    """(points, 2) unit normals of a path, to the left of the direction of travel."""
    tangent = np.gradient(np.asarray(positions, dtype=float), axis=0)
    length = np.linalg.norm(tangent, axis=1, keepdims=True)
    if np.any(length == 0):
        raise AugmentError("augment: the resampled path has a repeated point; its normal is undefined")
    tangent = tangent / length
    return np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)


def tube_bounds(path: np.ndarray, normal: np.ndarray, half_width: float, velocity_weight: float,
                tilt_weight: float) -> np.ndarray:
    """Steps 3 and 4: (points, 2, 6) the left (+normal) and right (-normal) bound states.

    Each bound is the path state moved ``half_width`` along its side's normal,
    with ``velocity_weight`` (m/s) and ``tilt_weight`` (rad) along the normal
    back towards the path added to its velocity and tilt.
    """
    out = np.repeat(np.asarray(path, dtype=float)[:, None, :], 2, axis=1)
    for side, sign in ((0, 1.0), (1, -1.0)):
        outward = sign * normal
        out[:, side, 0:2] += half_width * outward
        out[:, side, 2:4] -= velocity_weight * outward
        out[:, side, 4:6] -= tilt_weight * outward
    return out


def fill_tube(bounds: np.ndarray, across: int) -> np.ndarray:
    """Step 5: (points, across, 6) states from the left bound (0) to the right one (across - 1)."""
    t = np.linspace(0.0, 1.0, across)[None, :, None]
    return (1.0 - t) * bounds[:, :1, :] + t * bounds[:, 1:2, :]


def noise_range_start(values: np.ndarray, delta: np.ndarray, span: float) -> np.ndarray:
    """Step 6: where the uniform range of width ``span * delta`` starts for each value.

    Centred on the value, shifted near the ends so that value + noise stays in [-delta, delta].
    """
    width = span * delta
    return np.clip(values - width / 2, -delta, delta - width) - values


def noisy_copies(states: np.ndarray, copies: int, delta: np.ndarray, span: float, rng: np.random.Generator, *,
                 correlated: bool = False) -> np.ndarray:
    """Step 6: (m, copies, 6) noisy copies of (m, 6) states; noise on columns 2..5 (velocity, tilt).

    ``delta`` holds the four Delta of vx, vy, alpha, beta. With ``correlated``
    the uniform draw of vx's noise is also alpha's, and vy's is also beta's.
    """
    states = np.asarray(states, dtype=float)
    m = len(states)
    out = np.repeat(states[:, None, :], copies, axis=1)
    start = noise_range_start(states[:, 2:6], delta, span)  # (m, 4)
    if correlated:
        u = rng.random((m, copies, 2))
        u = np.concatenate([u, u], axis=2)  # vx with alpha, vy with beta
    else:
        u = rng.random((m, copies, 4))
    out[:, :, 2:6] += start[:, None, :] + u * (span * delta)
    return out


def run_delta(nominal: np.ndarray) -> np.ndarray:
    """(4,) the run's largest |vx|, |vy|, |alpha|, |beta| (the noise scales Delta)."""
    delta = np.abs(np.asarray(nominal)[:, 2:6]).max(axis=0)
    if np.any(delta <= 0):
        raise AugmentError("augment: the run never moves or never tilts along some axis (Delta = 0); "
                           "record a run of the expert that reaches the goal")
    return delta


def path_waypoints(layout: Layout, positions: np.ndarray) -> np.ndarray:
    """(points,) the last waypoint reached at each path point, tracked along the path in order."""
    tracker = PathTracker(BoardGeometry(layout), 1, check_jumps=False)
    tracker.place(positions[:1])
    out = np.empty(len(positions), np.int32)
    for i, p in enumerate(positions):
        tracker.update(p[None])
        out[i] = tracker.last_waypoint[0]
    return out


# -- the method ------------------------------------------------------------------
def augment(run: np.ndarray, layout: Layout, config: AugmentConfig) -> Tube:
    """The whole method on one run's (T, 6) state estimates."""
    run = np.asarray(run, dtype=float)
    if run.ndim != 2 or run.shape[1] != NX or not np.all(np.isfinite(run)):
        raise AugmentError(f"augment: the run must be (T, {NX}) finite states (x, y, vx, vy, alpha, beta), "
                           f"got shape {run.shape}")
    c = config
    nominal = resample(smooth(run, c.window), c.spacing_mm * 1e-3)
    if len(nominal) < 3:
        raise AugmentError(f"augment: the smoothed run gives only {len(nominal)} path points; record a longer run")
    delta = run_delta(nominal)
    bounds = tube_bounds(nominal, normals(nominal[:, :2]), c.tube_radii * layout.ball_radius,
                         c.velocity_weight, np.radians(c.tilt_weight_deg))
    tube = fill_tube(bounds, c.across).reshape(-1, NX)
    point = np.repeat(np.arange(len(nominal), dtype=np.int32), c.across)
    states = noisy_copies(tube, c.copies, delta, c.noise_span, np.random.default_rng(c.seed), correlated=c.correlated)
    if c.drop_in_holes:  # after the noise, so that every state kept is the one the method makes
        keep = ~in_holes(layout, tube[:, :2])
        states, point = states[keep], point[keep]
    return Tube(
        states=states.reshape(-1, NX).astype(np.float32),
        waypoints=np.repeat(path_waypoints(layout, nominal[:, :2])[point], c.copies),
        path=np.repeat(point, c.copies),
        nominal=nominal,
        bounds=bounds,
        delta=delta,
    )


def in_holes(layout: Layout, positions: np.ndarray) -> np.ndarray:
    """(m,) whether each ball centre lies within a hole's radius (the rig's rule for a lost ball)."""
    if len(layout.holes) == 0:
        return np.zeros(len(positions), bool)
    return np.linalg.norm(positions[:, None] - layout.holes[None], axis=2).min(axis=1) < layout.hole_radius
