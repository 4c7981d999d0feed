"""Controllers by name, for every command that closes a loop on the rig.

Each role builds its own controller; this table only wires names to them.
"""
from __future__ import annotations

import argparse
from typing import Callable

from actors.baseline import BaselineController
from actors.controller import Controller
from actors.rig_config import RigConfig
from common.layout import Layout
from deploy.errors import UsageError

Factory = Callable[[Layout, RigConfig, argparse.Namespace], Controller]


def _baseline(layout: Layout, rig: RigConfig, args: argparse.Namespace) -> Controller:
    return BaselineController(layout, rig.model)


CONTROLLERS: dict[str, Factory] = {"baseline": _baseline}


def make(name: str, layout: Layout, rig: RigConfig, args: argparse.Namespace) -> Controller:
    try:
        factory = CONTROLLERS[name]
    except KeyError:
        raise UsageError(f"unknown controller {name!r}; choose one of {sorted(CONTROLLERS)}") from None
    return factory(layout, rig, args)

# Functions that add a controller's own flags to ``sim`` (and other loop commands).
OPTION_HOOKS: list[Callable[[argparse.ArgumentParser], None]] = []


def describe(controller: Controller) -> dict:
    """Extra summary fields a controller reports about itself (e.g. its timing mode)."""
    info = getattr(controller, "describe", None)
    return info() if callable(info) else {}
