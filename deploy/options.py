"""Flags shared by several subcommands, defined once."""
from __future__ import annotations

import argparse

from actors import presets
from actors.rig_config import RigConfig
from common import config, layout
from common.layout import Layout


def add_layout(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--layout",
        default="brio",
        metavar="L",
        help=f"built-in board name {layout.builtin_boards()} or path to a layout JSON file (default: brio)",
    )


def add_rig(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("simulated rig")
    add_preset(group)
    group.add_argument("--rig-config", metavar="FILE", help="JSON file overriding RigConfig fields (see actors/rig_config.py)")
    group.add_argument("--surface", type=float, metavar="DEG", help="RMS slope of the surface irregularities in degrees (0: flat)")
    group.add_argument("--timeout", type=float, metavar="S", help="episode time limit in seconds")


def add_preset(parser) -> None:
    parser.add_argument("--preset", default=presets.DEFAULT, choices=sorted(presets.PRESETS),
                        help="rig preset that --rig-config and the flags override: real (model mismatch, a real "
                        "surface, sensing latency and lost frames; see actors/presets.py) or nominal (the ideal "
                        f"rig of before) (default: {presets.DEFAULT})")


def load_layout(args: argparse.Namespace) -> Layout:
    return layout.load(args.layout)


def rig_config(args: argparse.Namespace) -> RigConfig:
    """The preset, then ``--rig-config``, then the individual flags."""
    base = presets.preset(getattr(args, "preset", None) or presets.DEFAULT)
    cfg = config.load(RigConfig, getattr(args, "rig_config", None), base=base)
    overrides = {}
    if getattr(args, "surface", None) is not None:
        overrides["surface_deg"] = args.surface
    if getattr(args, "timeout", None) is not None:
        overrides["timeout_s"] = args.timeout
    return config.merge(cfg, overrides, "command line") if overrides else cfg


def non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text} must be >= 0")
    return value


def positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text} must be a positive integer")
    return value
