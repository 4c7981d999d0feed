"""Typed options of the commands, and the flag groups they share, each defined once.

A command builds its parser from these groups, then turns the parsed namespace
into frozen option values (``*.from_args``) once; the command and the
factories it calls read only those values, never the namespace. Flags that set
config fields are generated from the config dataclass (:class:`ConfigFlags`):
one flag per scalar field, typed by the field, with the field's doc line as
help and its default shown, so a field added to a config gets its flag.

A launcher hands each child process its whole options value (the command's
frozen ``*Options``) as one JSON file (``--settings FILE``, :func:`write_settings`),
never as flags turned back into a command line: the child reads its options as
they were built, and ``--settings`` is the only flag it is started with.
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import re
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

from actors.sim import presets
from actors.sim.config import RigConfig
from actors.ros.config import RosRigConfig
from common import config, layout
from common.frames import atomic_write
from common.layout import Layout
from deploy.errors import UsageError

T = TypeVar("T")

UNIT_METAVARS = {"s": "S", "ms": "MS", "m": "M", "mm": "MM", "deg": "DEG", "hz": "HZ"}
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

def _scalar(hint: Any) -> type | None:
    """The flag's type for a field typed ``hint``: int, float, str or bool, alone or ``| None``; else None."""
    if hint in (int, float, str, bool):
        return hint
    args = typing.get_args(hint)
    if type(None) in args and len(args) == 2:
        inner = next(a for a in args if a is not type(None))
        return inner if inner in (int, float, str, bool) else None
    return None


class ConfigFlags(Generic[T]):
    """One flag per scalar field of the config dataclass ``cls``.

    ``--field-name`` (underscores as dashes), typed by the field's annotation
    (``bool`` fields get ``--name/--no-name``; an ``X | None`` field's flag takes
    an X), the field's doc line as help. ``aliases`` adds shorter names for a field
    (``{"surface_deg": "--surface"}``); ``skip`` names fields the command sets itself.
    Nested configs are left to the config file. A field whose flag the command
    already defines by hand is left to that flag. Unset flags override nothing;
    a value the config refuses is reported with the flag that gave it.
    """

    def __init__(self, cls: type[T], *, aliases: dict[str, str] | None = None, defaults: T | None = None,
                 defaults_name: str = "", prefix: str = "", skip: tuple[str, ...] = (), dest_prefix: str | None = None):
        self.cls = cls
        self.prefix = prefix
        """Put before every flag's name (``ros-``: ``--ros-keys``), for configs whose field names would collide."""
        self.dest_prefix = f"{cls.__name__}." if dest_prefix is None else dest_prefix
        """Put before the field's name as argparse's dest (``RigConfig.``); ``""`` keeps the plain name, which a
        command built on another's flags can give its own defaults (``set_defaults(budget_s=900)``)."""
        self.aliases = dict(aliases or {})
        self.defaults = defaults
        """The values the help shows as defaults (those of ``cls()`` unless given)."""
        self.defaults_name = defaults_name
        """Where those defaults come from, for the help (``real preset``)."""
        self.dests: dict[str, str] = {}
        """Field name -> argparse dest, for the flags this instance added."""
        hints = typing.get_type_hints(cls)
        self.kinds = {f.name: _scalar(hints[f.name]) for f in dataclasses.fields(cls) if f.name not in skip}
        self.kinds = {name: kind for name, kind in self.kinds.items() if kind is not None}
        """Field name -> the type its flag takes, for every field that gets a flag."""
        unknown = (set(self.aliases) | set(skip)) - {f.name for f in dataclasses.fields(cls)}
        unknown |= set(self.aliases) - set(self.kinds)
        if unknown:
            raise ValueError(f"flags for {cls.__name__}: aliases or skips for unknown, skipped or nested fields "
                             f"{sorted(unknown)}")

    def flag(self, name: str) -> str:
        """The flag of the field ``name`` (``--ros-command-scale``)."""
        return f"--{self.prefix}{name.replace('_', '-')}"

    def add(self, group: argparse._ActionsContainer) -> None:
        docs = config.field_docs(self.cls)
        defaults = self.defaults if self.defaults is not None else self.cls()
        where = f" in the {self.defaults_name}" if self.defaults_name else ""
        taken = getattr(group, "_option_string_actions", {})
        for name, kind in self.kinds.items():
            names = [self.flag(name)] + ([self.aliases[name]] if name in self.aliases else [])
            if any(n in taken for n in names):
                continue  # defined by hand for this command
            dest = f"{self.dest_prefix}{name}"
            doc = docs.get(name, name).replace("``", "").rstrip(".").replace("%", "%%")  # argparse formats help with %
            default = getattr(defaults, name)
            shown = "" if default is None else f" (default: {default}{where})"  # the doc line says what None means
            kwargs: dict[str, Any] = {"dest": dest, "default": None, "help": doc + shown}
            if kind is bool:
                kwargs["action"] = argparse.BooleanOptionalAction
            else:
                suffix = name.rsplit("_", 1)[-1] if "_" in name else ""
                kwargs["type"] = kind
                kwargs["metavar"] = UNIT_METAVARS.get(suffix, {int: "N", float: "X", str: "NAME"}[kind])
            group.add_argument(*names, **kwargs)
            self.dests[name] = dest

    def overrides(self, args: argparse.Namespace) -> dict[str, Any]:
        """The fields set on the command line (field name -> value)."""
        values = ((name, getattr(args, dest, None)) for name, dest in self.dests.items())
        return {name: value for name, value in values if value is not None}

    def apply(self, overrides: dict[str, Any], *, path: str | None = None, base: T | None = None) -> T:
        """``base`` (default: the defaults of ``cls``), then the JSON file at ``path``, then ``overrides``
        (of :meth:`overrides`); immutable after. A value the config refuses is reported with its flag
        (``--beta 1.5: actor: beta 1.5 and beta_decay 0.5 must lie in [0, 1]``)."""
        cfg = config.load(self.cls, path, base=base)
        if not overrides:
            return cfg
        try:
            return config.merge(cfg, overrides, "command line")
        except config.ConfigError as exc:
            named = [name for name in overrides if re.search(rf"\b{name}\b", str(exc))] or list(overrides)
            raise config.ConfigError(f"{', '.join(self.given(name, overrides[name]) for name in named)}: {exc}") from None

    def given(self, name: str, value: Any) -> str:
        """The field ``name`` set to ``value`` as typed on the command line (``--beta 1.5``, ``--no-realtime``)."""
        if isinstance(value, bool):
            return self.flag(name) if value else f"--no-{self.prefix}{name.replace('_', '-')}"
        return f"{self.flag(name)} {value}"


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
        return RIG_FLAGS.apply(dict(self.overrides), path=self.file, base=presets.preset(self.preset))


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
    """(field, value) pairs set by flags, applied after the file."""

    @staticmethod
    def add(parser: argparse.ArgumentParser, *, with_rig: bool = True) -> None:
        """The ``--ros-*`` flags and ``--ros-config``; ``--rig`` too, unless the command drives no rig (``record``,
        ``replay`` and ``augment --run FILE.mcap`` read or write the rig's topics)."""
        group = parser.add_argument_group("physical rig over ROS 2 (actors/ros/config.py; with --rig ros)" if with_rig
                                          else "the rig's ROS 2 names and frame (actors/ros/config.py)")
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
        return ROS_FLAGS.apply(dict(self.overrides), path=self.file)


def rig_config(args: argparse.Namespace) -> RigConfig:
    """The rig's settings from :func:`add_rig`'s flags: the preset, then ``--rig-config``, then the flags
    (a command without those flags gets the default preset)."""
    if "rig_config" not in vars(args):
        return presets.preset(presets.DEFAULT)
    return RigOptions.from_args(args).config()


# -- the settings a launcher hands its child process ---------------------------------

def check_counts(options: Any, *, at_least_one: tuple[str, ...] = (), non_negative: tuple[str, ...] = (),
                 positive: tuple[str, ...] = ()) -> None:
    """A ValueError naming the first field of ``options`` (a command's options, perhaps read from a settings file,
    which no flag's type checked) out of its range; a field that is None is left out."""
    for names, ok, what in ((at_least_one, lambda v: v >= 1, "at least 1"), (non_negative, lambda v: v >= 0, ">= 0"),
                            (positive, lambda v: v > 0 and not math.isinf(v), "a finite number > 0")):
        for name in names:
            value = getattr(options, name)
            if value is not None and not ok(value):
                raise ValueError(f"{name} must be {what}, got {value}")


SETTINGS_FLAG = "--settings"
"""The one flag a launcher starts a child with: the file of its whole options."""


@dataclass(frozen=True)
class Handed:
    """What a launcher hands its child process in one file (``--settings FILE``), instead of flags."""

    command: str
    """The command the file is for (``learner``, ``labeler``, ``actor``, ``fake-rig``, ``router``)."""
    options: Any
    """The command's whole options value (its frozen ``*Options`` dataclass), as the launcher built it."""
    verbose: int = 0
    """The child's log level (the -v count)."""


def add_settings(parser: argparse.ArgumentParser, cls: type) -> None:
    """``--settings FILE``: the whole options of this command (``cls``), as a launcher hands them, read once when
    the command line is parsed (:func:`write_settings` writes it). A command given it reads no other flag."""
    command = parser.prog.split()[-1]
    parser.add_argument(
        SETTINGS_FLAG, metavar="FILE", default=None, type=functools.partial(read_settings, command=command, cls=cls),
        help=f"the options a launcher hands this process (labyrinth dagger: RUN_DIR/config/ROLE.json): one JSON "
             f"object {{\"command\": \"{command}\", \"verbose\": N, \"options\": {{...}}}} with every field of "
             f"{cls.__name__}, in place of every other flag")


def read_settings(path: str, *, command: str, cls: type) -> Handed:
    """The :class:`Handed` settings of the file at ``path``, for ``command`` (whose options are a ``cls``)."""
    try:
        raw = config.read_json(path)
        if not isinstance(raw, dict) or "options" not in raw:
            raise config.ConfigError(f"{path}: expected a JSON object with \"command\" and \"options\" (the settings "
                                     f"file labyrinth dagger writes), got {type(raw).__name__ if not isinstance(raw, dict) else sorted(raw)}")
        unknown = sorted(set(raw) - {"command", "options", "verbose"})
        if unknown:
            raise config.ConfigError(f"{path}: unknown key {unknown[0]!r}; a settings file holds command, verbose "
                                     "and options")
        if raw.get("command") != command:
            raise config.ConfigError(f"{path}: written for `labyrinth {raw.get('command')}`, not `labyrinth {command}`")
        verbose = raw.get("verbose", 0)
        if isinstance(verbose, bool) or not isinstance(verbose, int) or verbose < 0:
            raise config.ConfigError(f"{path}: verbose must be a whole number >= 0, got {verbose!r}")
        return Handed(command, config.build(cls, raw["options"], f"{path} options"), verbose)
    except config.ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def handed(parser: argparse.ArgumentParser, args: argparse.Namespace) -> Any | None:
    """The options a launcher handed this process with ``--settings`` (None if it was given none). Any other flag
    given beside it is refused: the file holds every setting, so a flag would be silently ignored."""
    settings = getattr(args, "settings", None)
    if settings is None:
        return None
    given = [action.option_strings[0] for action in parser._actions  # noqa: SLF001 - argparse lists no public way
             if action.option_strings and action.dest not in ("settings", "help", "handler")
             and getattr(args, action.dest, action.default) != action.default]
    if given:
        raise UsageError(f"{SETTINGS_FLAG} holds every setting of `labyrinth {settings.command}`, so {given[0]} would "
                         f"be ignored: give either the settings file or the flags")
    return settings.options


def write_settings(path: Path, command: str, options: Any, *, verbose: int = 0) -> Path:
    """Write ``options`` (``command``'s whole options value) as the settings file a child reads with ``--settings``."""
    record = {"command": command, "verbose": verbose, "options": config.to_dict(options)}
    return atomic_write(path, (json.dumps(record, indent=1, default=str) + "\n").encode())


def expert_config(path: str | None):
    """The offline expert: ``labeler.config.offline(online())`` without a file; with one, the reference expert
    (``ExpertConfig``'s defaults) as ``offline`` sets it, overridden by the JSON file at ``path``."""
    from labeler.config import offline, online

    return offline(online()) if not path else _expert_file(offline(), path)


def online_expert_config(path: str | None):
    """The online expert (the labellers of a DAgger run, the MPC in closed loop): ``labeler.config.online()``
    without a file; with one, ``ExpertConfig``'s defaults (the reference expert) overridden by the JSON file at
    ``path``, so that a file in deploy/experts/ names the same expert whatever the default is."""
    from labeler.config import ExpertConfig, online

    return online() if not path else _expert_file(ExpertConfig(), path)


def _expert_file(base, path: str):
    """``base`` with the settings of the ``--expert-config`` file at ``path``; a file that is missing, not JSON or
    names an unknown setting is refused, naming the file."""
    return config.merge(base, config.read_json(path, what="--expert-config"), path)
