"""Calibrate the ``real`` rig preset against the real rig's result (issue 9).

The real rig's MPC (46 +- 32 ms per plan) reached the goal of the hard board,
``cyberrunner_hard``, in 20 % of its runs, with 61.5 % average distance. This
tool runs the MPC with that latency emulated (``--mpc-latency-ms 46,32``) on
tuning seeds (1000 on by default; never the seeds that are reported) over a
grid of settings, and prints one JSON line per setting: success, distance,
the failures' last waypoints and the plans' median solve time. The solves are
timed by CPU time by default (``--clock``): wall time would count the other
jobs of a shared machine.

Each setting is a JSON object of RigConfig fields over the ``real`` preset::

    python tools/calibrate_rig.py --seeds 1000:1045 \\
        --setting '{"surface_deg": 0.2, "surface_dent_deg": 0.3}' \\
        --setting '{"surface_deg": 0.3, "surface_dent_deg": 0.45}'

Seeds are split over ``--workers`` processes, each running ``labyrinth sim``.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HARD = "cyberrunner_hard"


def _run(layout: str, setting: dict, seeds: range, extra: list[str]) -> list[dict]:
    """Episodes of one process: ``labyrinth sim`` on ``seeds`` with ``setting`` over the real preset."""
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
        json.dump(setting, f)
    cmd = [sys.executable, "-m", "deploy.cli", "sim", "--layout", layout, "--controller", "mpc", "--preset", "real",
           "--rig-config", f.name, "--episodes", str(len(seeds)), "--seed", str(seeds.start), "--json", *extra]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=True).stdout
    Path(f.name).unlink()
    data = json.loads(out)
    return [dict(e, plan_ms=data["summary"]["plan_ms"]["median"]) for e in data["episodes"]]


def measure(layout: str, setting: dict, seeds: range, workers: int, extra: list[str]) -> dict:
    """Success, distance and where the failures happened, over ``seeds``."""
    step = -(-len(seeds) // workers)
    parts = [range(s, min(s + step, seeds.stop)) for s in range(seeds.start, seeds.stop, step)]
    with ThreadPoolExecutor(len(parts)) as pool:
        episodes = [e for part in pool.map(lambda p: _run(layout, setting, p, extra), parts) for e in part]
    n = len(episodes)
    return {
        "setting": setting,
        "seeds": f"{seeds.start}:{seeds.stop}",
        "success_rate": round(sum(e["status"] == "goal" for e in episodes) / n, 3),
        "avg_distance": round(sum(e["distance"] for e in episodes) / n, 3),
        "failed_after_waypoint": sorted(e["last_waypoint"] for e in episodes if e["status"] != "goal"),
        "plan_ms_median": sorted({e["plan_ms"] for e in episodes}),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--layout", default=str(HARD), help="board (default: the built-in cyberrunner_hard)")
    p.add_argument("--seeds", default="1000:1030", help="tuning seeds START:STOP (default: 1000:1030)")
    p.add_argument("--setting", action="append", default=[], help="JSON object of RigConfig fields over the real preset")
    p.add_argument("--latency", default="46,32", help="emulated expert latency MEAN,STD in ms (default: 46,32)")
    p.add_argument("--clock", default="cpu", choices=("cpu", "wall"),
                   help="how the MPC's solves are timed (default: cpu, which other jobs on the machine do not inflate)")
    p.add_argument("--workers", type=int, default=2, help="processes per setting (default: 2)")
    args = p.parse_args()
    start, stop = (int(v) for v in args.seeds.split(":"))
    for text in args.setting or ["{}"]:
        result = measure(args.layout, json.loads(text), range(start, stop), args.workers, ["--mpc-latency-ms", args.latency, "--mpc-clock", args.clock])
        print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
