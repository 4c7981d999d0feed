"""``labyrinth sim``: closed-loop episodes on the simulated rig, with a summary."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tqdm import tqdm

from actors.episode import EpisodeResult, run_episode, summarize
from actors.rig import SimRig
from common import recording
from deploy import controllers, options


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="run closed-loop episodes on the simulated rig", description=__doc__)
    options.add_layout(p)
    p.add_argument("--controller", default="baseline", help=f"one of {sorted(controllers.CONTROLLERS)} (default: baseline)")
    p.add_argument("--episodes", type=options.positive_int, default=3, help="number of episodes (default: 3)")
    p.add_argument("--seed", type=options.non_negative_int, default=0, help="seed of the first episode; episode i uses seed+i")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--record", metavar="FILE", help="write the episodes' trajectories and state estimates to FILE (JSON) for `labyrinth show` and `augment`")
    options.add_rig(p)
    for add in controllers.OPTION_HOOKS:
        add(p)
    p.set_defaults(handler=main)


def run(args: argparse.Namespace) -> tuple[list[EpisodeResult], dict]:
    layout = options.load_layout(args)
    rig_cfg = options.rig_config(args)
    controller = controllers.make(args.controller, layout, rig_cfg, args)
    rig = SimRig(layout, rig_cfg)
    seeds = range(args.seed, args.seed + args.episodes)
    results = []
    bar = tqdm(seeds, desc=f"sim {layout.name} {args.controller}", unit="ep", disable=not sys.stderr.isatty(), file=sys.stderr)
    for seed in bar:
        results.append(run_episode(rig, controller, seed, record=bool(args.record)))
        bar.set_postfix(status=results[-1].status)
    summary = summarize(results)
    summary.update(layout=layout.name, controller=args.controller, **controllers.describe(controller))
    if args.record:
        _record(Path(args.record), layout.name, results)
    return results, summary


def main(args: argparse.Namespace) -> int:
    results, summary = run(args)
    if args.json:
        print(json.dumps({"episodes": [r.to_json() for r in results], "summary": summary}))
        return 0
    print(f"{'seed':>6} {'status':>8} {'steps':>6} {'time_s':>7} {'waypoint':>8} {'distance':>8}")
    for r in results:
        print(f"{r.seed:>6} {r.status:>8} {r.steps:>6} {r.time_s:>7.2f} {r.last_waypoint:>8} {r.distance:>8.3f}")
    s = summary
    per_wp = "n/a" if s["avg_time_per_waypoint_s"] is None else f"{s['avg_time_per_waypoint_s']:.3f} s"
    succ = "n/a" if s["avg_success_time_s"] is None else f"{s['avg_success_time_s']:.2f} s"
    print(
        f"\n{s['layout']} / {s['controller']}: success {s['success_rate']:.0%}, distance {s['avg_distance']:.1%}, "
        f"time per waypoint {per_wp}, success time {succ}, "
        f"control {s['control_ms']['mean']:.3f} +- {s['control_ms']['std']:.3f} ms"
    )
    return 0


def _record(path: Path, layout_name: str, results: list[EpisodeResult]) -> None:
    recording.save(path, recording.Recording(layout_name, tuple(r.recorded() for r in results)))
