"""Kalman filter that turns camera and tilt measurements into the state estimate.

Per axis the filter state is (p, v, theta, p_prev): position, velocity, tilt
and the position one frame earlier. The camera reports ``p_prev`` (one frame
of latency) and the tilt sensor reports ``theta``, so the latency is modelled
exactly instead of ignored. The model is the linearisation of the shared ball
model (:func:`common.dynamics.linearized`) at a typical rolling speed,
discretised exactly; unmodelled effects (surface slope, actuator lag, rolling
resistance) enter as process noise.

The filter is linear and every ball is measured at the same instants, so the
covariance and gains do not depend on the data: they are computed once and
shared by every ball of a batch, and a step is a few small matrix products.
When a camera frame is lost (for the whole batch at once) the filter predicts
through it and corrects with the tilt measurement alone; from a lost frame on
it carries its (shared) covariance step by step instead of reading the
precomputed gains, until the covariance is back at the steady state.

The filter knows only the nominal rig: the nominal ball model, the nominal
camera latency, no tilt latency, offset or backlash. Under the ``real``
preset those differ from the truth (:mod:`actors.sim.mismatch`).

Documented accuracy (baseline controller on the ``test`` board, seeds 0-1,
after the first 20 steps; tests/actors/test_kalman.py and test_kalman_real.py):

* ``nominal`` rig (surface 0.15 degrees RMS): position RMS error 0.58 / 0.56 mm
  (x / y; bound 0.8, the camera's noise is 1 mm), velocity 4.6 / 4.9 mm/s
  (bound 10), tilt 0.18 / 0.17 degrees (bound 0.22; the sensor's noise is 0.25);
* ``real`` rig (the filter knows only the nominal rig; surface 0.39 degrees,
  dents 0.585, as calibrated on 2026-12-17): position 0.84 / 0.61 mm (bound 1.0),
  velocity 10.9 / 6.1 mm/s (bound 13), tilt 0.18 / 0.18 degrees (bound 0.21);
  mean position error 0.27 / 0.10 mm (bound 0.35), mean velocity error 4.6 / 1.5
  mm/s (bound 6). The board's unknown slopes (surface, dents, tilt offset) move
  or hold the ball against what the tilt predicts, which the filter has no
  state for (with the surface at 0.33 degrees: 0.65 / 0.59 mm and 7.3 / 5.7 mm/s).
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from common import dynamics

MEMO_ENTRIES = 4096
"""Carried covariances remembered per filter, least recently used dropped first. Lost frames come at random,
so the sequences of carried covariances branch without end: unbounded (and at 100,000 entries, the bound
before), the memo grew an actor's memory by about 2 MB a minute over a 20-minute run. A few thousand hold the
sequences that do repeat (a single lost frame and its recovery); the rest cost a 2x2 inverse each."""


@dataclass(frozen=True)
class KalmanConfig:
    """Noise model of the filter."""

    accel_noise: float = 0.15
    """Process noise: unmodelled ball acceleration (m/s^2 per sqrt(Hz) scale)."""
    tilt_rate_noise: float = 0.3
    """Process noise: tilt rate not explained by the command (rad/s)."""
    reference_speed: float = 0.05
    """Rolling speed at which the model is linearised (m/s)."""
    gain_steps: int = 200
    """Steps of time-varying gains before the steady-state gain is used."""


class KalmanFilter:
    """Batch state estimator; one instance serves ``n`` balls measured together."""

    def __init__(self, model: dynamics.PlateModel, dt: float, position_noise: float, tilt_noise: float, latency_frames: int = 1, config: KalmanConfig | None = None):
        cfg = config or KalmanConfig()
        a6, b6 = dynamics.linearized(model, cfg.reference_speed)
        ad6, bd6 = dynamics.discretize(a6, b6, dt)
        axis = [0, 2, 4]  # x, vx, alpha rows of the 6-d model
        a = np.zeros((4, 4))
        a[:3, :3] = ad6[np.ix_(axis, axis)]
        a[3, 0] = 1.0  # p_prev <- p
        b = np.zeros(4)
        b[:3] = bd6[axis, 0]
        self.a, self.b = a, b
        self.h = np.array([[0, 0, 0, 1.0], [0, 0, 1.0, 0]]) if latency_frames else np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
        q = np.zeros((4, 4))
        q[1, 1] = (cfg.accel_noise * dt) ** 2
        q[0, 0] = (cfg.accel_noise * dt * dt / 2) ** 2
        q[2, 2] = (cfg.tilt_rate_noise * dt) ** 2
        r = np.diag([position_noise**2, max(tilt_noise, 1e-6) ** 2])
        self.q, self.r = q, r
        self.gains, self.priors = self._gains(a, q, r, cfg.gain_steps)
        self._h_tilt, self._r_tilt = self.h[1:], self.r[1:, 1:]
        self._memo: OrderedDict[tuple[bytes, bool], tuple[np.ndarray, np.ndarray | None]] = OrderedDict()
        self.p: np.ndarray | None = None
        """The covariance carried step by step once a frame was lost (None: the precomputed gains)."""
        self.steps = 0
        self.x = np.zeros((0, 2, 4))

    def _gains(self, a, q, r, steps) -> tuple[np.ndarray, np.ndarray]:
        """Gains of the first ``steps`` updates, and the covariance before each."""
        p = np.diag([1e-4, 1e-2, 1e-3, 1e-4])
        out, priors = [], []
        for _ in range(steps):
            priors.append(p)
            s = self.h @ p @ self.h.T + r
            k = p @ self.h.T @ np.linalg.inv(s)
            out.append(k)
            p = (np.eye(4) - k @ self.h) @ p
            p = a @ p @ a.T + q
        return np.array(out), np.array(priors)

    def reset(self, position: np.ndarray, tilt: np.ndarray) -> None:
        """Start ``n`` balls at rest at the measured (n, 2) position and tilt."""
        n = len(position)
        self.x = np.zeros((n, 2, 4))
        self.x[..., 0] = position
        self.x[..., 3] = position
        self.x[..., 2] = tilt
        self.steps = 0
        self.p = None

    def update(self, position_meas: np.ndarray, tilt_meas: np.ndarray, last_command: np.ndarray, *, camera: bool = True) -> np.ndarray:
        """Predict with the command applied since the last step, correct with the
        measurements, and return the (n, 6) estimate (x, y, vx, vy, alpha, beta).

        ``camera=False`` says the frame was lost: ``position_meas`` is ignored and
        the tilt alone corrects the prediction.
        """
        x = self.x @ self.a.T + last_command[..., None] * self.b
        if camera and self.p is None:
            z = np.stack([position_meas, tilt_meas], axis=-1)  # (n, 2 axes, 2 meas)
            k = self.gains[min(self.steps, len(self.gains) - 1)]
            innovation = z - x @ self.h.T
            self.x = x + innovation @ k.T
        else:
            self._update_carried(x, position_meas, tilt_meas, camera)
        self.steps += 1
        return self.estimate

    def _update_carried(self, x: np.ndarray, position_meas, tilt_meas, camera: bool) -> None:
        """One update with the covariance carried step by step (from a lost frame on)."""
        if self.p is None:
            self.p = self.priors[min(self.steps, len(self.priors) - 1)]
        k, self.p = self._carried_gain(self.p, camera)
        if camera:
            h, z = self.h, np.stack([position_meas, tilt_meas], axis=-1)
        else:
            h, z = self._h_tilt, tilt_meas[..., None]
        self.x = x + (z - x @ h.T) @ k.T

    def _carried_gain(self, p: np.ndarray, camera: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Gain for prior ``p`` and the next prior (None once back at the steady state, past the
        precomputed schedule, within 1e-7 relative: the precomputed steady gain takes over).

        The covariance does not depend on the data, so the sequences after a lost
        frame repeat exactly: they are remembered by prior and measurement.
        """
        key = (p.tobytes(), camera)
        hit = self._memo.get(key)
        if hit is not None:
            self._memo.move_to_end(key)
            return hit
        h, r = (self.h, self.r) if camera else (self._h_tilt, self._r_tilt)
        ph = p @ h.T
        k = ph @ np.linalg.inv(h @ ph + r)
        nxt = p - k @ ph.T
        nxt = self.a @ nxt @ self.a.T + self.q
        nxt = 0.5 * (nxt + nxt.T)  # the short form's asymmetric round-off would grow step by step
        steady = self.priors[-1]
        if camera and self.steps >= len(self.priors) and np.abs(nxt - steady).max() <= 1e-7 * np.abs(steady).max():
            nxt = None
        self._memo[key] = (k, nxt)
        if len(self._memo) > MEMO_ENTRIES:
            self._memo.popitem(last=False)
        return k, nxt

    def correct(self, index: np.ndarray, position: np.ndarray, velocity: np.ndarray) -> None:
        """Overwrite the position and velocity of balls ``index`` (a constraint the model lacks)."""
        self.x[index, :, 0] = position
        self.x[index, :, 1] = velocity

    @property
    def estimate(self) -> np.ndarray:
        x = self.x
        return np.concatenate([x[..., 0], x[..., 1], x[..., 2]], axis=1)
