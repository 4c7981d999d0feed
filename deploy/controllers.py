"""Controllers by name, for every command that closes a loop on the rig.

Each role builds its own controller; this table only wires names to them.
"""
from __future__ import annotations

import argparse
from typing import Callable

from actors.baseline import BaselineController
from common.roles import Controller
from actors.policy import EVALUATORS, NetworkController
from actors.rig_config import RigConfig
from common import modelfile
from common.layout import Layout
from deploy.errors import UsageError

Factory = Callable[[Layout, RigConfig, argparse.Namespace], Controller]


def _baseline(layout: Layout, rig: RigConfig, args: argparse.Namespace) -> Controller:
    return BaselineController(layout, rig.model)


def _network(layout: Layout, rig: RigConfig, args: argparse.Namespace) -> Controller:
    if not getattr(args, "model", None):
        raise UsageError("--controller nn needs --model MODEL (a file written by `labyrinth train`)")
    policy = modelfile.load(args.model, board=layout.name)
    return NetworkController(policy, inference=getattr(args, "inference", "auto"))


def _mpc(layout: Layout, rig: RigConfig, args: argparse.Namespace) -> Controller:
    from labeler.expert import Expert
    from labeler.policy import MpcPolicy

    expert = Expert(layout, rig.model, dt=rig.dt)  # the nominal model: the rig's truth stays in the rig
    latency = getattr(args, "mpc_latency_ms", None) or (0.0, 0.0)
    try:
        return MpcPolicy(expert, timing=getattr(args, "mpc_timing", "realistic"), latency_ms=latency,
                         clock=getattr(args, "mpc_clock", "wall"))
    except ValueError as exc:
        raise UsageError(f"{exc}; check --mpc-timing and --mpc-latency-ms") from None


def latency_ms(text: str) -> tuple[float, float]:
    """``MEAN[,STD]`` in milliseconds, for ``--mpc-latency-ms``."""
    try:
        parts = [float(p) for p in text.split(",")]
    except ValueError:
        parts = []
    if len(parts) not in (1, 2) or any(not (p >= 0) for p in parts):
        raise argparse.ArgumentTypeError(f"{text!r}: expected MEAN or MEAN,STD in ms, both >= 0 (e.g. 46,32)")
    return (parts[0], parts[1] if len(parts) == 2 else 0.0)



CONTROLLERS: dict[str, Factory] = {"baseline": _baseline, "mpc": _mpc, "nn": _network}


def make(name: str, layout: Layout, rig: RigConfig, args: argparse.Namespace) -> Controller:
    try:
        factory = CONTROLLERS[name]
    except KeyError:
        raise UsageError(f"unknown controller {name!r}; choose one of {sorted(CONTROLLERS)}") from None
    return factory(layout, rig, args)

# Functions that add a controller's own flags to ``sim`` (and other loop commands).
def _network_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("network controller (--controller nn)")
    group.add_argument("--model", metavar="MODEL", help="model file written by `labyrinth train`")
    group.add_argument("--inference", default="auto", choices=["auto", *EVALUATORS],
                       help="inference path (default: auto, the fastest measured at start)")



def _mpc_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("mpc controller")
    group.add_argument(
        "--mpc-timing",
        choices=("realistic", "ideal"),
        default="realistic",
        help="realistic: plans and commands take effect after their measured solve time; "
        "ideal: computation takes no time (default: realistic)",
    )
    group.add_argument(
        "--mpc-latency-ms",
        type=latency_ms,
        metavar="MEAN[,STD]",
        help="add an emulated latency to every plan in the realistic mode, drawn per plan (gamma, seeded by "
        "the episode); 46,32 emulates the real rig's expert (default: none)",
    )
    group.add_argument(
        "--mpc-clock",
        choices=("wall", "cpu"),
        default="wall",
        help="how the realistic mode measures a solve: wall time, or the process's CPU time, which other "
        "processes on a shared machine do not inflate (default: wall)",
    )



OPTION_HOOKS: list[Callable[[argparse.ArgumentParser], None]] = [_mpc_options, _network_options]


def describe(controller: Controller) -> dict:
    """Extra summary fields a controller reports about itself (e.g. its timing mode)."""
    return controller.describe()
