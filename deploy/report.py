"""The final comparison of a DAgger run and its curve, for :func:`deploy.run_end.finish`: the network against
the expert on the same held-out seeds (in ``labyrinth eval``'s table), and the held-out distance of each version
against its labelled samples.

Episodes run in a small process pool (one controller and seed per task), so
the expert's slow episodes use both cores. Each task builds its controller
from its frozen ControllerOptions (the network's model file, the MPC's settings) and its rig from the frozen RigConfig (this
machine's own pool of processes, started here; nothing crosses a wire).
"""
from __future__ import annotations

import logging
from typing import TYPE_CHECKING
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from actors.episode import EpisodeResult, Summary
from actors.eval_table import Table
from actors.sim.config import RigConfig
from deploy.run_summary import Comparison, Entry, EpisodeRow, Evaluation

if TYPE_CHECKING:
    from deploy.controllers import ControllerOptions

log = logging.getLogger(__name__)


def _episode(task: tuple) -> EpisodeResult:
    """One episode of one controller (runs in a pool worker; the task is frozen configs and plain values, the
    controller is built here by the same factory as ``labyrinth sim``'s)."""
    options, layout_name, rig_cfg, seed = task
    from actors.episode import run_episode
    from actors.sim.rig import SimRig
    from common import layout as layouts
    from deploy import controllers

    board = layouts.load(layout_name)
    controller = controllers.make(options, board, rig_cfg)
    return run_episode(SimRig(board, rig_cfg), controller, seed)


def compare(controllers: dict[str, ControllerOptions], *, layout: str, rig: RigConfig, seeds: list[int],
            workers: int = 2) -> dict[str, list[EpisodeResult]]:
    """Per controller name: its episodes on ``seeds`` on the rig ``rig``, in the seeds' order."""
    tasks = [(name, (options, layout, rig, seed)) for name, options in controllers.items() for seed in seeds]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        results = list(pool.map(_episode, [t for _, t in tasks]))
    episodes: dict[str, list[EpisodeResult]] = {}
    for (name, _), result in zip(tasks, results):
        episodes.setdefault(name, []).append(result)
    return episodes


def entry(episodes: list[EpisodeResult]) -> Entry:
    """One controller's episodes and their :class:`actors.episode.Summary` (distance, success rate, control
    time mean and 99th percentile), rounded as the run's summary keeps them."""
    s = Summary.of(episodes)
    return Entry(episodes=tuple(EpisodeRow.of(r) for r in episodes), distance=round(s.avg_distance, 4),
                 success_rate=round(s.success_rate, 4), control_ms=round(s.control_ms_mean, 4),
                 control_ms_p99=round(s.control_ms_p99, 4))


def comparison(episodes: dict[str, list[EpisodeResult]]) -> Comparison:
    """The network's and the expert's entries (``compare``'s controllers ``network``, if any, and ``expert``)."""
    return Comparison(network=entry(episodes["network"]) if "network" in episodes else None,
                      expert=entry(episodes["expert"]))


def table(episodes: dict[str, list[EpisodeResult]], board: str, seeds: list[int]) -> Table:
    """The comparison as ``labyrinth eval`` reports it: the method's table, one column per controller, beside the
    real rig's figures."""
    return Table(board, tuple(seeds), {name: Summary.of(runs).to_json() for name, runs in episodes.items()})


def plot_curve(evals: dict[int, Evaluation], expert_distance: float | None, out: Path, *, title: str) -> Path:
    """Episode distance of each evaluated version against the labelled samples it was trained on."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    versions = sorted(evals)
    x = [evals[v].samples for v in versions]
    y = [evals[v].distance for v in versions]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(x, y, "o-", color="tab:blue", label="network (held-out episodes)")
    for v, xi, yi in zip(versions, x, y):
        ax.annotate(f"v{v}", (xi, yi), fontsize=7, textcoords="offset points", xytext=(0, 5), ha="center")
    if expert_distance is not None:
        ax.axhline(expert_distance, color="tab:green", linestyle="--", label=f"expert (MPC) {expert_distance:.0%}")
    ax.set_xlabel("labelled samples")
    ax.set_ylabel("average distance along the path")
    ax.set_ylim(-0.02, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    ax.set_title(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
