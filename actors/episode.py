"""Closed-loop episodes on the simulated rig, and the one summary of a controller's episodes."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from common.files.recording import RecordedEpisode
from common.rig import GOAL, Outcome, Rig
from common.roles import Controller, StepContext


@dataclass(frozen=True)
class EpisodeResult(Outcome):
    """One episode, scored on the true state, with its control times (and what was seen, when recorded)."""

    control_ms: tuple[float, ...] = field(repr=False, default=())
    """Time spent computing each control (ms)."""
    trajectory: np.ndarray | None = field(repr=False, default=None)
    """(steps + 1, 2) true ball positions, when recorded."""
    estimates: np.ndarray | None = field(repr=False, default=None)
    """(steps, 6) the state estimates the controller acted on, when recorded."""

    def recorded(self) -> RecordedEpisode:
        """The episode as a recording holds it (run it with ``record=True``)."""
        if self.trajectory is None:
            raise ValueError("episode: nothing recorded; run it with run_episode(..., record=True)")
        return RecordedEpisode(seed=self.seed, status=self.status, steps=self.steps, time_s=self.time_s,
                               last_waypoint=self.last_waypoint, distance=self.distance,
                               trajectory=self.trajectory, estimates=self.estimates)


def run_episode(rig: Rig, controller: Controller, seed: int, *, record: bool = False) -> EpisodeResult:
    """Run one ball from the start until goal, fall or timeout."""
    if rig.n != 1:
        raise ValueError("run_episode drives a single-ball rig; build the rig with one ball (n=1)")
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
        time_s=obs.step * rig.dt,
        last_waypoint=len(rig.layout.waypoints) - 1 if status == GOAL else progress.last_waypoint,
        distance=1.0 if status == GOAL else progress.fraction,
        control_ms=tuple(control_ms),
        trajectory=np.array(path) if record else None,
        estimates=np.array(seen).reshape(-1, 6) if record else None,
    )


@dataclass(frozen=True)
class Summary:
    """What one controller's episodes scored: the method's table 3.1, and the runs behind it.

    * ``control_ms_mean``, ``control_ms_std``, ``control_ms_p99``: wall time per control step over every
      step of every run;
    * ``avg_distance``: the mean fraction of the path covered;
    * ``success_rate``: the share of runs that reached the goal;
    * ``time_per_waypoint_s``: per run, its time over the last waypoint it reached (runs that reached at
      least one), averaged over runs (None without one);
    * ``success_time_s``: the mean time of the successful runs (None without one);
    * ``seeds``, ``statuses``, ``last_waypoints``: each run's, in order.
    """

    seeds: tuple[int, ...]
    statuses: tuple[str, ...]
    last_waypoints: tuple[int, ...]
    avg_distance: float
    success_rate: float
    time_per_waypoint_s: float | None
    success_time_s: float | None
    control_ms_mean: float
    control_ms_std: float
    control_ms_p99: float

    @classmethod
    def of(cls, results: Sequence[EpisodeResult]) -> Summary:
        if not results:
            raise ValueError("episode summary: no episodes to summarise; run at least one")
        control = np.concatenate([np.asarray(r.control_ms, float) for r in results])
        per_waypoint = [r.time_s / r.last_waypoint for r in results if r.last_waypoint > 0]
        successes = [r.time_s for r in results if r.status == GOAL]
        return cls(
            seeds=tuple(int(r.seed) for r in results),
            statuses=tuple(r.status for r in results),
            last_waypoints=tuple(int(r.last_waypoint) for r in results),
            avg_distance=float(np.mean([r.distance for r in results])),
            success_rate=len(successes) / len(results),
            time_per_waypoint_s=float(np.mean(per_waypoint)) if per_waypoint else None,
            success_time_s=float(np.mean(successes)) if successes else None,
            control_ms_mean=float(control.mean()) if len(control) else 0.0,
            control_ms_std=float(control.std()) if len(control) else 0.0,
            control_ms_p99=float(np.percentile(control, 99)) if len(control) else 0.0,
        )

    @property
    def runs(self) -> int:
        return len(self.seeds)

    def to_json(self) -> dict:
        """The figures as ``labyrinth sim --json`` and ``labyrinth eval``'s report show them."""
        return {
            "runs": self.runs,
            "control_ms": {"mean": self.control_ms_mean, "std": self.control_ms_std},
            "avg_distance": self.avg_distance,
            "success_rate": self.success_rate,
            "time_per_waypoint_s": self.time_per_waypoint_s,
            "success_time_s": self.success_time_s,
            "last_waypoints": list(self.last_waypoints),
            "statuses": list(self.statuses),
            "seeds": list(self.seeds),
        }
