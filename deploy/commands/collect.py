"""``labyrinth collect``: labelled states from closed-loop episodes on the simulated rig.

``--controller`` labels exactly each state the driver visits; ``--driver``
(default: the same controller) steers the ball. With ``--controller mpc`` the
labels are the MPC expert's (``labeler.expert.Expert.label``: the nonlinear
MPC, the linear MPC as fallback, each row with its solver, status, solve time
and warm start; a state neither could label is kept with NaN commands), and
``--driver mpc`` lets the closed-loop MPC drive. ``mpc-privileged`` (labeller
or driver) is the expert told each episode's true ball and lean
(``labeler.privileged``): its rows name another teacher
(``mpc-privileged@DIGEST``, ``labyrinth data info``). Behaviour cloning lets the
expert drive and label; DAgger lets the network drive (``--driver nn --model
M``) and the expert label. Samples go to append-only shards in ``--out`` (see
common/files/dataset.py); ``--run`` names the run, so that the episode ids of runs
that write into one dataset never collide.
"""
from __future__ import annotations

import argparse
import json
import uuid
from dataclasses import dataclass

import numpy as np

from actors.collect import ControllerLabeller, collect
from actors.sim.rig import SimRig
from common import config, layout as layouts
from common.files.dataset import NO_POLICY, SOURCES, ShardWriter
from deploy import controllers
from deploy.controllers import ControllerOptions
from deploy.errors import UsageError
from deploy.options import Episodes, RigOptions, add_layout, non_negative_float

MAX_SEED = 1 << 32
"""Episode seeds are 32-bit (see common.files.dataset.episode_id)."""


@dataclass(frozen=True)
class CollectOptions:
    """Everything ``labyrinth collect`` is told."""

    layout: str
    """Built-in board name or layout file."""
    episodes: Episodes
    """Which seeded episodes to run."""
    labeller: ControllerOptions
    """Who labels each visited state."""
    driver: ControllerOptions
    """Who steers the ball."""
    rig: RigOptions
    """The simulated rig's settings."""
    out: str
    """Dataset directory."""
    run: str
    """Name of this collection run, recorded in the shards; episode ids derive from it."""
    noise: float = 0.0
    """Std of the Gaussian noise on the executed command, never on the label (rad/s)."""
    source: str = "offline"
    """Provenance recorded with each sample: one of common.files.dataset.SOURCES."""

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "CollectOptions":
        return cls(layout=args.layout, episodes=Episodes.from_args(args),
                   labeller=ControllerOptions.from_args(args, args.controller),
                   driver=ControllerOptions.from_args(args, args.driver or args.controller),
                   rig=RigOptions.from_args(args), out=args.out, run=args.run or f"collect-{uuid.uuid4().hex[:12]}",
                   noise=args.noise, source=args.source)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("collect", help="write labelled states from simulated episodes to dataset shards", description=__doc__)
    add_layout(p)
    controllers.add_choice(p, help="labeller of every visited state (mpc: the expert's label; mpc-privileged: the "
                           "expert told each episode's true ball and lean, another teacher)", privileged=True)
    controllers.add_choice(p, "--driver", default=None, help="controller that steers the ball (default: the labeller)",
                           privileged=True)
    Episodes.add(p, default=10)
    p.add_argument("--noise", type=non_negative_float, default=0.0, metavar="RAD_S",
                   help="std of Gaussian noise on the executed command, never on the label (default: 0)")
    p.add_argument("--source", choices=SOURCES, default="offline", help="provenance recorded with each sample (default: offline)")
    p.add_argument("--out", required=True, metavar="DIR", help="dataset directory; new shards are added, old ones kept")
    p.add_argument("--run", metavar="NAME", help="name of this run, recorded in the shards (default: a fresh random one)")
    RigOptions.add(p)
    controllers.add_settings(p)
    p.set_defaults(handler=lambda args: main(CollectOptions.from_args(args)))


def main(options: CollectOptions) -> int:
    if options.episodes.seeds.stop > MAX_SEED:
        raise UsageError(f"--seed {options.episodes.seed} with --episodes {options.episodes.count} passes seed 2**32 - 1; "
                         "episode seeds are 32-bit, pass a smaller --seed")
    layout = layouts.load(options.layout)
    rig_cfg = options.rig.config()
    rig = SimRig(layout, rig_cfg)
    truth = controllers.simulator_truth(rig)
    driver = controllers.make(options.driver, layout, rig_cfg, truth=truth)
    if options.labeller == options.driver and options.labeller.name not in ("mpc", controllers.PRIVILEGED):
        labeller = ControllerLabeller(driver)  # a stateless controller labels what it drives with
    else:
        labeller = controllers.make_labeller(options.labeller, layout, rig_cfg, truth=truth)
    version = controllers.describe(driver).get("policy_version", NO_POLICY)
    meta = {"board": layout.name, "run": options.run, "labeller": options.labeller.name, "driver": options.driver.name,
            "noise": options.noise, "rig": config.to_dict(rig_cfg), "teacher": labeller.teacher}
    with ShardWriter(options.out, meta=meta) as writer:
        stats = collect(rig, driver=driver, labeller=labeller, seeds=options.episodes.seeds,
                        writer=writer, run=options.run, source=options.source, policy_version=version,
                        noise=options.noise, rng=np.random.default_rng(options.episodes.seed))
    print(json.dumps({"out": options.out, "run": options.run, "shards": [str(p) for p in writer.paths],
                      "episodes": stats.episodes, "samples": stats.samples, "statuses": stats.statuses,
                      "labels": stats.labels}))
    return 0
