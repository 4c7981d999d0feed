"""``labyrinth sim``: closed-loop episodes on the simulated rig, with a summary."""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass

from tqdm import tqdm

from actors.episode import EpisodeResult, Summary, run_episode
from actors.sim.rig import SimRig
from common import layout as layouts
from common.files import recording
from deploy import controllers
from deploy.controllers import ControllerOptions
from deploy.options import Episodes, RigOptions, add_layout


@dataclass(frozen=True)
class SimOptions:
    """Everything ``labyrinth sim`` is told."""

    layout: str
    """Built-in board name or layout file."""
    episodes: Episodes
    """Which seeded episodes to run."""
    controller: ControllerOptions
    """The controller in the loop."""
    rig: RigOptions
    """The simulated rig's settings."""
    json: bool = False
    """Print one JSON object instead of a table."""
    record: str | None = None
    """Write the episodes to this file for ``labyrinth show`` and ``labyrinth bench policy``."""

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "SimOptions":
        return cls(layout=args.layout, episodes=Episodes.from_args(args),
                   controller=ControllerOptions.from_args(args, args.controller), rig=RigOptions.from_args(args),
                   json=args.json, record=args.record)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="run closed-loop episodes on the simulated rig", description=__doc__)
    add_layout(p)
    controllers.add_choice(p)
    Episodes.add(p, default=3)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--record", metavar="FILE",
                   help="write the episodes (true positions, state estimates) to FILE for `labyrinth show` and `augment`")
    RigOptions.add(p)
    controllers.add_settings(p)
    p.set_defaults(handler=lambda args: main(SimOptions.from_args(args)))


def run(options: SimOptions) -> tuple[list[EpisodeResult], dict]:
    layout = layouts.load(options.layout)
    rig_cfg = options.rig.config()
    controller = controllers.make(options.controller, layout, rig_cfg)
    rig = SimRig(layout, rig_cfg)
    results = []
    bar = tqdm(options.episodes.seeds, desc=f"sim {layout.name} {options.controller.name}", unit="ep",
               disable=not sys.stderr.isatty(), file=sys.stderr)
    for seed in bar:
        results.append(run_episode(rig, controller, seed, record=bool(options.record)))
        bar.set_postfix(status=results[-1].status)
    summary = Summary.of(results).to_json()
    summary.update(layout=layout.name, controller=options.controller.name, **controllers.describe(controller))
    if options.record:
        recording.save(options.record, recording.Recording(layout.name, tuple(r.recorded() for r in results)))
    return results, summary


def main(options: SimOptions) -> int:
    results, summary = run(options)
    if options.json:
        print(json.dumps({"episodes": [r.to_json() for r in results], "summary": summary}))
        return 0
    print(f"{'seed':>6} {'status':>8} {'steps':>6} {'time_s':>7} {'waypoint':>8} {'distance':>8}")
    for r in results:
        print(f"{r.seed:>6} {r.status:>8} {r.steps:>6} {r.time_s:>7.2f} {r.last_waypoint:>8} {r.distance:>8.3f}")
    s = summary
    per_wp = "n/a" if s["time_per_waypoint_s"] is None else f"{s['time_per_waypoint_s']:.3f} s"
    succ = "n/a" if s["success_time_s"] is None else f"{s['success_time_s']:.2f} s"
    print(
        f"\n{s['layout']} / {s['controller']}: success {s['success_rate']:.0%}, distance {s['avg_distance']:.1%}, "
        f"time per waypoint {per_wp}, success time {succ}, "
        f"control {s['control_ms']['mean']:.3f} +- {s['control_ms']['std']:.3f} ms"
    )
    return 0
