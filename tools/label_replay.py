"""DAgger-like states labelled by two experts in two processes, for experts that cannot share one (issue 34).

``bench mpc --reference`` labels every state with both experts in one process, which two experts on different
BLASFEO builds cannot share (labeler/kernels.py). Here one process draws the states as ``bench mpc`` does
(``PerturbedStates``: rollouts from a perturbed state near the path, moved on under the driving expert's labels),
labels them and saves them; another labels the same states in the same order and episodes (the same warm starts)
and prints the difference of the two experts' commands (rad/s, the larger axis) and each one's fallbacks::

    python tools/label_replay.py draw --layout cyberrunner_hard --expert-config deploy/experts/reference.json \
        --states 2000 --out hard.npz
    python tools/label_replay.py replay --layout cyberrunner_hard --expert-config deploy/experts/fast-haswell.json \
        --saved hard.npz
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from actors.sim.config import RigConfig  # noqa: E402
from common import config, layout as layouts  # noqa: E402
from common.roles import NMPC, StepContext  # noqa: E402
from deploy.bench.mpc import command_differences, drive_rollouts  # noqa: E402
from labeler.config import ExpertConfig  # noqa: E402
from labeler.expert import Expert  # noqa: E402


def _label(expert: Expert, seen: np.ndarray, step: int, waypoint: int, episode: int) -> tuple[np.ndarray, str]:
    label = expert.label(seen, StepContext(step=step, waypoint=waypoint, episode=episode))
    return (label.commands if label.ok else np.full(2, np.nan)), label.solver


def draw(expert: Expert, layout, rig: RigConfig, n: int, rollout: int, seed: int, out: Path) -> None:
    rows, commands, solvers = [], [], []

    def label(seen: np.ndarray, context: StepContext) -> np.ndarray:
        command, solver = _label(expert, seen, context.step, context.waypoint, context.episode)
        rows.append((*seen, context.step, context.waypoint, context.episode))
        commands.append(command)
        solvers.append(solver)
        return command

    drive_rollouts(layout, rig, seed, n, rollout, label)
    np.savez(out, rows=np.array(rows), commands=np.array(commands), solvers=np.array(solvers))


def replay(expert: Expert, saved: Path) -> dict:
    d = np.load(saved)
    labelled = [_label(expert, r[:6], int(r[6]), int(r[7]), int(r[8])) for r in d["rows"]]
    commands = np.array([c for c, _ in labelled])
    return {"states": len(commands), **command_differences(commands, d["commands"]),
            "fallback": sum(s != NMPC for _, s in labelled), "fallback_saved": int(np.sum(d["solvers"] != NMPC))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("mode", choices=("draw", "replay"))
    parser.add_argument("--layout", default="brio")
    parser.add_argument("--expert-config", metavar="FILE", help="the expert's --expert-config file (default: the online one)")
    parser.add_argument("--states", type=int, default=2000)
    parser.add_argument("--rollout", type=int, default=6)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--out", type=Path, help="draw: where to save the states and labels (.npz)")
    parser.add_argument("--saved", type=Path, help="replay: the file draw saved")
    args = parser.parse_args()
    layout, rig = layouts.load(args.layout), RigConfig()
    expert = Expert(layout, rig.model, config.load(ExpertConfig, args.expert_config), dt=rig.dt)
    if args.mode == "draw":
        if args.out is None:
            parser.error("draw needs --out FILE")
        draw(expert, layout, rig, args.states, args.rollout, args.seed, args.out)
    else:
        if args.saved is None:
            parser.error("replay needs --saved FILE")
        print(json.dumps(replay(expert, args.saved)))


if __name__ == "__main__":
    main()
