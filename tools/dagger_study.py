"""Issue 18's study: DAgger recipes side by side on the simulated rig, in one process.

Each round collects whole episodes until at least ``--min-labels`` new
labels: the MPC expert labels exactly every visited state (every
``--label-every``-th), the expert drives each step with probability beta
(falling linearly from 1 to 0 over ``--beta-rounds``; 0 lets the network
drive from round 1 on), otherwise the current network drives, with Gaussian
noise of ``--noise`` rad/s on the executed command (DART; the label stays
clean). ``--stall-s`` ends an episode once no new waypoint was reached for
that long (the states of a ball held at one spot are nearly one state).
Then the network trains on everything gathered so far, ``--epochs`` passes
from the last round's weights (``--steps`` optimiser steps instead, when
given), and drives ``--eval-episodes`` held-out seeds deterministically.
One JSON line per round: labels so far, distance and success on the
evaluation seeds, wall time of labelling, training and evaluation::

    python tools/dagger_study.py --layout brio --rounds 15 --out runs/study/textbook
    python tools/dagger_study.py --layout brio --rounds 15 --noise 0.3 --stall-s 4 --out runs/study/dart

Tune on the default seeds (collection 20000 on, evaluation 25000 on); report
on others (``--eval-seed``).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from actors.episode import Summary, run_episode  # noqa: E402
from actors.policy import NetworkController  # noqa: E402
from actors.sim.rig import SimRig  # noqa: E402
from actors.threads import limit_blas_threads  # noqa: E402
from common import layout as layouts, modelfile  # noqa: E402
from common.files.dataset import Samples, concat, episode_id  # noqa: E402
from common.roles import StepContext  # noqa: E402
from actors.sim import presets  # noqa: E402
from learner.config import TrainConfig  # noqa: E402
from learner.train import fit  # noqa: E402


def collect_round(rig, expert, policy, *, seeds, min_labels, beta, noise, label_every, stall_steps, rng, run):
    """Whole episodes until ``min_labels`` new labels; the expert labels, the mixture drives."""
    driver = NetworkController(policy, layout=rig.layout, inference="numpy") if policy is not None else None
    limit = rig.config.model.rate_max
    parts, labels, statuses = [], 0, {}
    while labels < min_labels:
        seed = next(seeds)
        episode = episode_id(run, seed)
        obs = rig.reset(seed)
        expert.forget()
        rows: dict[str, list] = {"s": [], "u": [], "step": [], "wp": [], "solver": []}
        best_wp, best_step = int(obs.waypoint[0]), 0
        while obs.running[0]:
            state = obs.estimate[0].copy()
            context = StepContext(obs.step, int(obs.waypoint[0]), episode)
            label = None
            if obs.step % label_every == 0:
                label = expert.label(state, context)
                if label.ok:
                    for key, value in zip(rows, (state, label.commands, obs.step, context.waypoint, label.solver)):
                        rows[key].append(value)
            if driver is None or rng.uniform() < beta:
                if label is None:
                    label = expert.label(state, context)
                u = label.commands if label.ok else np.zeros(2)
            else:
                u = driver.act(state, context)
                if noise > 0:
                    u = np.clip(u + rng.normal(0.0, noise, 2), -limit, limit)
            obs = rig.step(u)
            if obs.waypoint[0] > best_wp:
                best_wp, best_step = int(obs.waypoint[0]), obs.step
            elif stall_steps and obs.step - best_step > stall_steps:
                break
        status = str(obs.status[0]) if not obs.running[0] else "stalled"
        statuses[status] = statuses.get(status, 0) + 1
        if rows["s"]:
            parts.append(Samples.build(np.array(rows["s"]), np.array(rows["u"]), episode=episode,
                                       step=np.array(rows["step"]), source="online", solver=rows["solver"],
                                       waypoint=np.array(rows["wp"]), teacher=expert.teacher))
            labels += len(rows["s"])
    return parts, labels, statuses


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--layout", default="brio")
    p.add_argument("--preset", default="real", choices=("real", "nominal"))
    p.add_argument("--rounds", type=int, default=15)
    p.add_argument("--min-labels", type=int, default=1000, help="new labels per round at least (whole episodes)")
    p.add_argument("--beta-rounds", type=int, default=15, help="beta falls from 1 to 0 over R rounds (0: expert in round 0 only)")
    p.add_argument("--noise", type=float, default=0.0, help="std of the noise on the network's executed command (rad/s)")
    p.add_argument("--label-every", type=int, default=1)
    p.add_argument("--stall-s", type=float, default=0.0, help="end an episode after S s without a new waypoint (0: off)")
    p.add_argument("--epochs", type=int, default=10, help="passes over all data per round, from the last weights")
    p.add_argument("--steps", type=int, default=0, help="optimiser steps per round instead of --epochs (0: off)")
    p.add_argument("--features", default="estimate", choices=("estimate", "path"), help="the network's inputs")
    p.add_argument("--plan-delay", type=int, default=2,
                   help="the label: the tracker along the plan of this many steps before (0: the plan's first command)")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--seed", type=int, default=20000, help="first collection seed")
    p.add_argument("--eval-seed", type=int, default=25000, help="first evaluation seed")
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--timeout-s", type=float, default=45.0, help="episode time-out of collection")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    import torch

    torch.set_num_threads(1)
    limit_blas_threads(1)
    from labeler.config import ExpertConfig
    from labeler.expert import Expert

    layout = layouts.load(args.layout)
    rig_cfg = presets.preset(args.preset)
    rig = SimRig(layout, replace(rig_cfg, timeout_s=args.timeout_s))
    eval_rig = SimRig(layout, rig_cfg)
    expert = Expert(layout, rig_cfg.model, ExpertConfig(plan_delay_steps=args.plan_delay), dt=rig_cfg.dt)
    rng = np.random.default_rng(args.seed)
    seeds = iter(range(args.seed, 1 << 31))
    stall_steps = int(round(args.stall_s * rig_cfg.control_hz)) if args.stall_s > 0 else 0
    args.out.mkdir(parents=True, exist_ok=True)
    parts, policy, t_start = [], None, time.monotonic()
    for r in range(args.rounds):
        beta = max(0.0, 1.0 - r / args.beta_rounds) if args.beta_rounds > 0 else (1.0 if r == 0 else 0.0)
        t0 = time.monotonic()
        new, labels, statuses = collect_round(rig, expert, policy, seeds=seeds, min_labels=args.min_labels, beta=beta,
                                              noise=args.noise, label_every=args.label_every, stall_steps=stall_steps,
                                              rng=rng, run=f"study-{r}")
        parts.extend(new)
        t1 = time.monotonic()
        data = concat(parts)
        parts = [data]
        epochs = args.epochs
        if args.steps:
            epochs = max(1, math.ceil(args.steps / math.ceil(len(data) / args.batch)))
        cfg = TrainConfig(epochs=epochs, batch_size=args.batch, lr=args.lr, validation_fraction=0.0, seed=r,
                          device="cpu", features=args.features)
        result = fit(data, cfg, board=layout.name, init=policy, policy_version=r, progress=False,
                     renormalise=policy is not None, layout=layout)
        policy = result.policy
        t2 = time.monotonic()
        controller = NetworkController(policy, layout=layout, inference="numpy")
        ev = Summary.of([run_episode(eval_rig, controller, args.eval_seed + i) for i in range(args.eval_episodes)])
        t3 = time.monotonic()
        print(json.dumps({"round": r, "beta": round(beta, 3), "labels": len(data), "new": labels, "episodes": statuses,
                          "distance": round(ev.avg_distance, 4), "success": round(ev.success_rate, 3),
                          "loss": round(result.train_loss, 5), "epochs": epochs, "label_s": round(t1 - t0, 1),
                          "train_s": round(t2 - t1, 1), "eval_s": round(t3 - t2, 1),
                          "wall_s": round(t3 - t_start, 1)}), flush=True)
        modelfile.save(args.out / f"m{r}.safetensors", policy)
    return 0


if __name__ == "__main__":
    sys.exit(main())
