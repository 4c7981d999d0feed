"""The rig's ROS 2 settings as flags, for ``record``, ``replay`` and ``augment --run FILE.mcap``.

The RosRigConfig flags of :mod:`deploy.options` (``--ros-keys``,
``--ros-domain``, ``--ros-namespace``, ``--ros-state-topic``,
``--ros-command-topic``, ``--ros-reset-service``, the frame's
``--ros-origin-x-m``, ``--ros-sign-x`` ...) and ``--ros-config FILE``, as the
actor has them, without its ``--rig``: these commands read or write the rig's
topics, they drive no rig.
"""
from __future__ import annotations

import argparse

from actors.ros_config import RosRigConfig
from deploy import options


def add(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("the rig's ROS 2 names and frame (actors/ros_config.py)")
    group.add_argument("--ros-config", metavar="FILE", help="JSON file overriding RosRigConfig fields; flags win")
    options.ROS_FLAGS.add(group)


def ros_config(args: argparse.Namespace) -> RosRigConfig:
    """The defaults, then ``--ros-config``, then the flags (ConfigError, which the command line reports, if wrong)."""
    return options.apply(RosRigConfig, args.ros_config, options.ROS_FLAGS.overrides(args))
