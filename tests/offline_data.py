"""Small offline inputs for tests: a synthetic expert-like run along a board's path, its states file."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from common.files import recording, statefile
from common.geometry import BoardGeometry
from common.layout import Layout
from labeler.offline.augment import AugmentConfig, augment

DT = 1 / 55


def synthetic_run(layout: Layout, *, speed: float = 0.05, seed: int = 0, until: float = 1.0) -> np.ndarray:
    """(T, 6) estimates of a ball rolling along the path at ``speed`` up to ``until`` of its length, with
    small tilts and 1 mm of estimation noise."""
    g = BoardGeometry(layout)
    rng = np.random.default_rng(seed)
    arcs = np.arange(0.0, until * g.length, speed * DT)
    pos = g.point_at(arcs)
    vel = np.gradient(pos, DT, axis=0)
    tilt = 0.02 * np.stack([np.sin(arcs * 40), np.cos(arcs * 30)], axis=1)
    states = np.concatenate([pos, vel, tilt], axis=1)
    states[:, :2] += rng.normal(0.0, 0.001, (len(states), 2))
    return states


def write_recording(path: Path, layout: Layout, run: np.ndarray, status: str = "goal") -> Path:
    episode = recording.RecordedEpisode(seed=0, status=status, steps=len(run), time_s=len(run) * DT, last_waypoint=0,
                                        distance=1.0, trajectory=np.concatenate([run[:, :2], run[-1:, :2]]),
                                        estimates=run)
    return recording.save(path, recording.Recording(layout.name, (episode,)))


def small_states(path: Path, layout: Layout, *, n: int, across: int = 3, copies: int = 2, start: float = 0.3) -> statefile.StateFile:
    """A states file of the first ``n`` tube states from ``start`` of the path on (a few labels' work)."""
    tube = augment(synthetic_run(layout), layout, AugmentConfig(window=10, across=across, copies=copies))
    first = int(start * len(tube.states))
    cut = slice(first, first + n)
    statefile.write(path, layout, tube.states[cut], tube.waypoints[cut], tube.path[cut] - tube.path[first],
                    {"method": {"across": across, "copies": copies}, "nominal": tube.nominal.tolist(),
                     "bounds": tube.bounds.tolist()})
    return statefile.open_states(path)
