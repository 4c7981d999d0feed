"""Baseline controller: a cascaded P/PD path follower, the sanity reference.

Outer loop: a carrot point ``lookahead`` metres ahead along the path sets a
desired velocity. Middle loop: the velocity error sets a desired acceleration,
hence a desired tilt through the shared model's gain. Inner loop: the tilt
error sets the tilt-rate command.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from actors.controller import Controller, StepContext
from common.dynamics import PlateModel
from common.geometry import BoardGeometry
from common.layout import Layout


@dataclass(frozen=True)
class BaselineConfig:
    """Gains and limits of the path follower."""

    lookahead_m: float = 0.012
    """Distance ahead along the path of the carrot point (m)."""
    position_gain: float = 3.0
    """Desired velocity per metre of position error (1/s)."""
    max_speed: float = 0.06
    """Cap on the desired speed (m/s)."""
    velocity_gain: float = 5.0
    """Desired acceleration per m/s of velocity error (1/s)."""
    tilt_gain: float = 15.0
    """Tilt-rate command per radian of tilt error (1/s)."""


class BaselineController(Controller):
    name = "baseline"

    def __init__(self, layout: Layout, model: PlateModel | None = None, config: BaselineConfig | None = None):
        self.geometry = BoardGeometry(layout)
        self.model = model or PlateModel()
        self.config = config or BaselineConfig()

    def carrot(self, position: np.ndarray, waypoint: int) -> np.ndarray:
        """The point ``lookahead`` ahead of the ball's projection on the path."""
        g = self.geometry
        first = min(waypoint, len(g.path) - 1)
        s, d, _ = g.project(position, first, first + 3)
        arc = s[np.argmin(d)] + self.config.lookahead_m
        return _point_at(g, arc)

    def act(self, state: np.ndarray, context: StepContext) -> np.ndarray:
        c, m = self.config, self.model
        pos, vel, tilt = state[0:2], state[2:4], state[4:6]
        v_des = c.position_gain * (self.carrot(pos, context.waypoint) - pos)
        speed = np.linalg.norm(v_des)
        if speed > c.max_speed:
            v_des *= c.max_speed / speed
        a_des = c.velocity_gain * (v_des - vel) + m.damping * vel
        s_max = np.sin(m.tilt_max)
        tilt_des = np.arcsin(np.clip(a_des / m.gain, -s_max, s_max))
        return np.clip(c.tilt_gain * (tilt_des - tilt), -m.rate_max, m.rate_max)


def _point_at(g: BoardGeometry, arc: float) -> np.ndarray:
    arc = min(max(arc, 0.0), g.length)
    i = int(np.clip(np.searchsorted(g.cumulative, arc, side="right") - 1, 0, len(g.path) - 1))
    a, b = g.path[i, :2], g.path[i, 2:]
    seg = g.cumulative[i + 1] - g.cumulative[i]
    t = 0.0 if seg <= 0 else (arc - g.cumulative[i]) / seg
    return a + min(t, 1.0) * (b - a)
