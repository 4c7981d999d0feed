"""Typed options of the commands, and the flag groups they share, each defined once.

A command builds its parser from these groups, then turns the parsed namespace
into frozen option values (``*.from_args``) once; the command and the
factories it calls read only those values, never the namespace. Flags that set
config fields are generated from the config dataclass (:class:`ConfigFlags`):
one flag per scalar field, typed by the field, with the field's doc line as
help and its default shown, so a field added to a config gets its flag.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import typing
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from actors.sim import presets
from actors.sim.config import RigConfig
from actors.ros_config import RosRigConfig
from common import config, layout
from common.layout import Layout

T = TypeVar("T")

UNIT_METAVARS = {"s": "S", "ms": "MS", "m": "M", "deg": "DEG", "hz": "HZ"}
"""Field-name suffix -> metavar of the generated flag (``timeout_s`` -> ``--timeout-s S``)."""


# -- value parsers --------------------------------------------------------------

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


def non_negative_float(text: str) -> float:
    value = float(text)
    if not value >= 0 or math.isinf(value):
        raise argparse.ArgumentTypeError(f"{text} must be a finite number >= 0")
    return value


def positive_float(text: str) -> float:
    value = float(text)
    if not value > 0 or math.isinf(value):
        raise argparse.ArgumentTypeError(f"{text} must be a finite number > 0")
    return value


# -- flags generated from a config dataclass --------------------------------------

class ConfigFlags(Generic[T]):
    """One flag per scalar field of the config dataclass ``cls``.

    ``--field-name`` (underscores as dashes), typed by the field's annotation
    (``bool`` fields get ``--name/--no-name``), the field's doc line as help.
    ``aliases`` adds shorter names for a field (``{"surface_deg": "--surface"}``).
    Nested configs are left to the config file. A field whose flag the command
    already defines by hand is left to that flag. Unset flags override nothing.
    """

    def __init__(self, cls: type[T], *, aliases: dict[str, str] | None = None, defaults: T | None = None,
                 defaults_name: str = "", prefix: str = ""):
        self.cls = cls
        self.prefix = prefix
        """Put before every flag's name (``ros-``: ``--ros-keys``), for configs whose field names would collide."""
        self.aliases = dict(aliases or {})
        self.defaults = defaults
        """The values the help shows as defaults (those of ``cls()`` unless given)."""
        self.defaults_name = defaults_name
        """Where those defaults come from, for the help (``real preset``)."""
        self.dests: dict[str, str] = {}
        """Field name -> argparse dest, for the flags this instance added."""
        hints = typing.get_type_hints(cls)
        self.fields = [f for f in dataclasses.fields(cls) if hints[f.name] in (int, float, str, bool)]
        self.hints = hints
        unknown = set(self.aliases) - {f.name for f in self.fields}
        if unknown:
            raise ValueError(f"flags for {cls.__name__}: aliases for unknown or nested fields {sorted(unknown)}")

    def add(self, group: argparse._ActionsContainer) -> None:
        docs = config.field_docs(self.cls)
        defaults = self.defaults if self.defaults is not None else self.cls()
        where = f" in the {self.defaults_name}" if self.defaults_name else ""
        taken = getattr(group, "_option_string_actions", {})
        for f in self.fields:
            names = [f"--{self.prefix}{f.name.replace('_', '-')}"] + ([self.aliases[f.name]] if f.name in self.aliases else [])
            if any(name in taken for name in names):
                continue  # defined by hand for this command
            kind = self.hints[f.name]
            dest = f"{self.cls.__name__}.{f.name}"
            doc = docs.get(f.name, f.name).replace("``", "").rstrip(".").replace("%", "%%")  # argparse formats help with %
            default = getattr(defaults, f.name)
            kwargs: dict[str, Any] = {"dest": dest, "default": None, "help": f"{doc} (default: {default}{where})"}
            if kind is bool:
                kwargs["action"] = argparse.BooleanOptionalAction
            else:
                suffix = f.name.rsplit("_", 1)[-1] if "_" in f.name else ""
                kwargs["type"] = kind
                kwargs["metavar"] = UNIT_METAVARS.get(suffix, {int: "N", float: "X", str: "NAME"}[kind])
            group.add_argument(*names, **kwargs)
            self.dests[f.name] = dest

    def overrides(self, args: argparse.Namespace) -> dict[str, Any]:
        """The fields set on the command line (field name -> value)."""
        values = ((name, getattr(args, dest, None)) for name, dest in self.dests.items())
        return {name: value for name, value in values if value is not None}

    def argv(self, overrides) -> list[str]:
        """The flags that set ``overrides`` ((field, value) pairs) again, for a child process."""
        out: list[str] = []
        for name, value in overrides:
            flag = f"{self.prefix}{name.replace('_', '-')}"
            if isinstance(value, bool):
                out.append(f"--{flag}" if value else f"--no-{flag}")
            else:
                out += [f"--{flag}", str(value)]
        return out


def apply(cls: type[T], path: str | None, overrides: dict[str, Any], base: T | None = None) -> T:
    """``base`` (default: the defaults of ``cls``), then the JSON file at ``path``, then ``overrides``;
    immutable after."""
    cfg = config.load(cls, path, base=base)
    return config.merge(cfg, overrides, "command line") if overrides else cfg


# -- shared groups ------------------------------------------------------------------

def add_layout(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--layout",
        default="brio",
        metavar="L",
        help=f"built-in board name {layout.builtin_boards()} or path to a layout JSON file (default: brio)",
    )


def load_layout(args: argparse.Namespace) -> Layout:
    """The board of ``--layout`` (for commands that read their namespace directly)."""
    return layout.load(args.layout)


@dataclass(frozen=True)
class Episodes:
    """Which seeded episodes a command runs."""

    count: int
    """Number of episodes."""
    seed: int
    """Seed of the first episode; episode i uses seed + i."""

    @property
    def seeds(self) -> range:
        return range(self.seed, self.seed + self.count)

    @staticmethod
    def add(parser: argparse.ArgumentParser, *, default: int) -> None:
        parser.add_argument("--episodes", type=positive_int, default=default, metavar="N",
                            help=f"number of episodes (default: {default})")
        parser.add_argument("--seed", type=non_negative_int, default=0, metavar="N",
                            help="seed of the first episode; episode i uses seed+i (default: 0)")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "Episodes":
        return cls(count=args.episodes, seed=args.seed)


RIG_FLAGS = ConfigFlags(RigConfig, aliases={"surface_deg": "--surface", "timeout_s": "--timeout"},
                        defaults=presets.preset(presets.DEFAULT), defaults_name=f"{presets.DEFAULT} preset")
"""A flag per scalar RigConfig field (``--surface`` and ``--timeout`` are the short names of two)."""


def add_preset(parser: argparse._ActionsContainer) -> None:
    """``--preset``: the rig preset that the file and the flags override."""
    parser.add_argument("--preset", default=presets.DEFAULT, choices=sorted(presets.PRESETS),
                        help="rig preset that --rig-config and the flags override: real (model mismatch, a real "
                        "surface, sensing latency and lost frames; actors/sim/presets.py) or nominal (the ideal "
                        f"rig of before) (default: {presets.DEFAULT})")


@dataclass(frozen=True)
class RigOptions:
    """The simulated rig's settings as the command line gives them."""

    file: str | None
    """JSON file overriding RigConfig fields."""
    overrides: tuple[tuple[str, Any], ...] = ()
    """(field, value) pairs set by flags, applied after the file."""
    preset: str = presets.DEFAULT
    """The preset (actors/sim/presets.py) that the file and the flags override."""

    @staticmethod
    def add(parser: argparse.ArgumentParser) -> None:
        group = parser.add_argument_group("simulated rig (actors/sim/config.py; nested fields such as model: --rig-config)")
        add_preset(group)
        group.add_argument("--rig-config", metavar="FILE", help="JSON file overriding RigConfig fields over the preset")
        RIG_FLAGS.add(group)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "RigOptions":
        return cls(file=args.rig_config, overrides=tuple(RIG_FLAGS.overrides(args).items()),
                   preset=getattr(args, "preset", None) or presets.DEFAULT)

    def config(self) -> RigConfig:
        """The preset, then the file, then the flags."""
        return apply(RigConfig, self.file, dict(self.overrides), base=presets.preset(self.preset))

    def argv(self) -> list[str]:
        """The same settings as flags, for a child process of the same command line."""
        out = ["--preset", self.preset]
        out += ["--rig-config", self.file] if self.file else []
        return out + RIG_FLAGS.argv(self.overrides)


def add_rig(parser: argparse.ArgumentParser) -> None:
    """The rig's flags, :meth:`RigOptions.add` (for commands that read their namespace directly)."""
    RigOptions.add(parser)


RIGS = ("sim", "ros")
ROS_FLAGS = ConfigFlags(RosRigConfig, prefix="ros-")
"""A flag per RosRigConfig field: ``--ros-keys``, ``--ros-domain``, ``--ros-reset``, ``--ros-command-scale`` ..."""


@dataclass(frozen=True)
class RosOptions:
    """Which rig the actor drives, and the physical one's ROS 2 settings as the command line gives them."""

    rig: str = "sim"
    """``sim`` (the simulated rig) or ``ros`` (a CyberRunner board over ROS 2 through Zenoh)."""
    file: str | None = None
    """JSON file overriding RosRigConfig fields."""
    overrides: tuple[tuple[str, Any], ...] = ()

    @staticmethod
    def add(parser: argparse.ArgumentParser, *, with_rig: bool = True) -> None:
        """The ``--ros-*`` flags and ``--ros-config``; ``--rig`` too, unless the command drives no rig (``record``,
        ``replay`` and ``augment --run FILE.mcap`` read or write the rig's topics)."""
        group = parser.add_argument_group("physical rig over ROS 2 (actors/ros_config.py; with --rig ros)" if with_rig
                                          else "the rig's ROS 2 names and frame (actors/ros_config.py)")
        if with_rig:
            group.add_argument("--rig", choices=RIGS, default="sim",
                               help="the rig to drive: sim (the simulated rig) or ros (a CyberRunner board's ROS 2 "
                                    "topics through Zenoh: zenoh-bridge-ros2dds or rmw_zenoh) (default: sim)")
        group.add_argument("--ros-config", metavar="FILE", help="JSON file overriding RosRigConfig fields; flags win")
        ROS_FLAGS.add(group)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "RosOptions":
        return cls(rig=getattr(args, "rig", "sim") or "sim", file=getattr(args, "ros_config", None),
                   overrides=tuple(ROS_FLAGS.overrides(args).items()))

    def config(self) -> RosRigConfig:
        """The defaults, then the file, then the flags."""
        return apply(RosRigConfig, self.file, dict(self.overrides))

    def argv(self) -> list[str]:
        """The same settings as flags, for a child process."""
        out = ["--rig", self.rig] + (["--ros-config", self.file] if self.file else [])
        return out + ROS_FLAGS.argv(self.overrides)


def rig_config(args: argparse.Namespace) -> RigConfig:
    """The rig's settings from :func:`add_rig`'s flags: the preset, then ``--rig-config``, then the flags
    (a command without those flags gets the default preset)."""
    if "rig_config" not in vars(args):
        return presets.preset(presets.DEFAULT)
    return RigOptions.from_args(args).config()
