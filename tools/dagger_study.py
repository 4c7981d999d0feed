"""A textbook DAgger on the simulated rig, run with the project's own commands (issue 18's study).

Per round: ``labyrinth collect`` labels exactly every visited state with the
MPC expert (whole episodes, until at least ``--min-labels`` new labels), the
expert driving in round 0 and the current network after it (optionally with
Gaussian noise on the executed command, DART, the label clean); then
``labyrinth train`` fits the network on everything gathered so far,
``--epochs`` passes continuing from the previous round's weights; then
``labyrinth sim`` drives the new network on evaluation seeds (never the
collection seeds). Prints one JSON line per round: labels so far, the
network's distance and success on the evaluation seeds, and wall time::

    python tools/dagger_study.py --layout brio --rounds 15 --out runs/study/textbook
    python tools/dagger_study.py --layout brio --rounds 15 --noise 0.3 --out runs/study/dart
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def labyrinth(*args: str) -> dict:
    """One ``labyrinth`` command in a child process; its last line of JSON."""
    done = subprocess.run([sys.executable, "-m", "deploy.cli", *args], cwd=ROOT, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"labyrinth {' '.join(args)} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--layout", default="brio")
    p.add_argument("--rounds", type=int, default=15)
    p.add_argument("--min-labels", type=int, default=1000, help="new labels per round at least (whole episodes)")
    p.add_argument("--epochs", type=int, default=10, help="passes over all data per round, from the last weights")
    p.add_argument("--lr", default="0.001")
    p.add_argument("--batch", default="128")
    p.add_argument("--noise", default="0", help="std of the noise on the executed command when the network drives (rad/s)")
    p.add_argument("--seed", type=int, default=20000, help="first collection seed")
    p.add_argument("--eval-seed", type=int, default=25000, help="first evaluation seed")
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--timeout-s", default="45", help="episode time-out of collection and evaluation")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    data, model = args.out / "data", None
    seed, labels, t0 = args.seed, 0, time.monotonic()
    for r in range(args.rounds):
        driver = ["--driver", "mpc"] if model is None else ["--driver", "nn", "--model", str(model), "--noise", args.noise]
        new = 0
        while new < args.min_labels:
            got = labyrinth("collect", "--layout", args.layout, "--controller", "mpc", *driver, "--episodes", "2",
                            "--seed", str(seed), "--timeout-s", args.timeout_s, "--source", "online", "--out", str(data))
            new, seed = new + got["samples"], seed + 2
        out = args.out / f"m{r}.safetensors"
        init = ["--init", str(model)] if model is not None else []
        trained = labyrinth("train", "--data", str(data), "--out", str(out), *init, "--epochs", str(args.epochs),
                            "--batch", args.batch, "--lr", args.lr, "--lr-schedule", "constant", "--threads", "1")
        model, labels = out, trained["samples"]
        ev = labyrinth("sim", "--layout", args.layout, "--controller", "nn", "--model", str(model), "--episodes",
                       str(args.eval_episodes), "--seed", str(args.eval_seed), "--timeout-s", args.timeout_s, "--json")["summary"]
        print(json.dumps({"round": r, "labels": labels, "distance": round(ev["avg_distance"], 4),
                          "success": round(ev["success_rate"], 3), "wall_s": round(time.monotonic() - t0, 1),
                          "loss": trained["learner/loss"]}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
