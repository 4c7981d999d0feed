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

Documented accuracy (tests/actors/test_kalman.py: default rig, surface on,
baseline controller on the ``test`` board): position RMS error below 0.8 mm
(the camera's noise is 1 mm), velocity RMS error below 10 mm/s, tilt RMS
error below 0.22 degrees (the sensor's noise is 0.25).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common import dynamics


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
        self.gains = self._gains(a, q, r, cfg.gain_steps)
        self.steps = 0
        self.x = np.zeros((0, 2, 4))

    def _gains(self, a, q, r, steps) -> np.ndarray:
        p = np.diag([1e-4, 1e-2, 1e-3, 1e-4])
        out = []
        for _ in range(steps):
            s = self.h @ p @ self.h.T + r
            k = p @ self.h.T @ np.linalg.inv(s)
            out.append(k)
            p = (np.eye(4) - k @ self.h) @ p
            p = a @ p @ a.T + q
        return np.array(out)

    def reset(self, position: np.ndarray, tilt: np.ndarray) -> None:
        """Start ``n`` balls at rest at the measured (n, 2) position and tilt."""
        n = len(position)
        self.x = np.zeros((n, 2, 4))
        self.x[..., 0] = position
        self.x[..., 3] = position
        self.x[..., 2] = tilt
        self.steps = 0

    def update(self, position_meas: np.ndarray, tilt_meas: np.ndarray, last_command: np.ndarray) -> np.ndarray:
        """Predict with the command applied since the last step, correct with the
        measurements, and return the (n, 6) estimate (x, y, vx, vy, alpha, beta)."""
        x = self.x @ self.a.T + last_command[..., None] * self.b
        z = np.stack([position_meas, tilt_meas], axis=-1)  # (n, 2 axes, 2 meas)
        k = self.gains[min(self.steps, len(self.gains) - 1)]
        innovation = z - x @ self.h.T
        self.x = x + innovation @ k.T
        self.steps += 1
        return self.estimate

    def correct(self, index: np.ndarray, position: np.ndarray, velocity: np.ndarray) -> None:
        """Overwrite the position and velocity of balls ``index`` (a constraint the model lacks)."""
        self.x[index, :, 0] = position
        self.x[index, :, 1] = velocity

    @property
    def estimate(self) -> np.ndarray:
        x = self.x
        return np.concatenate([x[..., 0], x[..., 1], x[..., 2]], axis=1)
