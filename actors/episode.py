"""Closed-loop episodes on the simulated rig, and the evaluation table's summary."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from actors.sim.rig import GOAL, SimRig
from common.recording import RecordedEpisode
from common.roles import Controller, StepContext


@dataclass(frozen=True)
class EpisodeResult:
    """One episode, scored on the true state."""

    seed: int
    status: str
    steps: int
    time_s: float
    last_waypoint: int
    distance: float
    """Fraction of the path length covered, 0 to 1."""
    control_ms: tuple[float, ...] = field(repr=False, default=())
    """Time spent computing each control (ms)."""
    trajectory: np.ndarray | None = field(repr=False, default=None)
    """(steps + 1, 2) true ball positions, when recorded."""
    estimates: np.ndarray | None = field(repr=False, default=None)
    """(steps, 6) the state estimates the controller acted on, when recorded."""

    def to_json(self) -> dict:
        return {
            "seed": self.seed,
            "status": self.status,
            "steps": self.steps,
            "time_s": round(self.time_s, 4),
            "last_waypoint": self.last_waypoint,
            "distance": round(self.distance, 4),
        }

    def recorded(self) -> RecordedEpisode:
        """The episode as a recording holds it (run it with ``record=True``)."""
        if self.trajectory is None:
            raise ValueError("episode: nothing recorded; run it with run_episode(..., record=True)")
        return RecordedEpisode(seed=self.seed, status=self.status, steps=self.steps, time_s=self.time_s,
                               last_waypoint=self.last_waypoint, distance=self.distance,
                               trajectory=self.trajectory, estimates=self.estimates)


def run_episode(rig: SimRig, controller: Controller, seed: int, *, record: bool = False) -> EpisodeResult:
    """Run one ball from the start until goal, fall or timeout."""
    if rig.n != 1:
        raise ValueError("run_episode drives a single-ball rig; build SimRig(..., n=1)")
    obs = rig.reset(seed)
    controller.reset(seed)
    path = [rig.true_state[0, :2].copy()] if record else None
    seen = [] if record else None
    control_ms = []
    while obs.running[0]:
        context = StepContext(obs.step, int(obs.waypoint[0]), seed)
        if record:
            seen.append(obs.estimate[0].copy())
        t0 = time.perf_counter()
        u = controller.act(obs.estimate[0], context)
        control_ms.append((time.perf_counter() - t0) * 1e3)
        obs = rig.step(u)
        if record:
            path.append(rig.true_state[0, :2].copy())
    progress = rig.true_progress(0)
    status = str(obs.status[0])
    return EpisodeResult(
        seed=seed,
        status=status,
        steps=obs.step,
        time_s=obs.step * rig.config.dt,
        last_waypoint=len(rig.layout.waypoints) - 1 if status == GOAL else progress.last_waypoint,
        distance=1.0 if status == GOAL else progress.fraction,
        control_ms=tuple(control_ms),
        trajectory=np.array(path) if record else None,
        estimates=np.array(seen).reshape(-1, 6) if record else None,
    )


def summarize(results: list[EpisodeResult]) -> dict:
    """The real rig's table: success rate, distance, time per waypoint, success time, control time."""
    n = len(results)
    successes = [r for r in results if r.status == GOAL]
    per_waypoint = [r.time_s / r.last_waypoint for r in results if r.last_waypoint > 0]
    control = np.concatenate([np.asarray(r.control_ms) for r in results]) if n else np.zeros(0)
    return {
        "episodes": n,
        "success_rate": len(successes) / n if n else 0.0,
        "avg_distance": float(np.mean([r.distance for r in results])) if n else 0.0,
        "avg_time_per_waypoint_s": float(np.mean(per_waypoint)) if per_waypoint else None,
        "avg_success_time_s": float(np.mean([r.time_s for r in successes])) if successes else None,
        "control_ms": {
            "mean": float(control.mean()) if len(control) else 0.0,
            "std": float(control.std()) if len(control) else 0.0,
        },
    }
