"""``labyrinth record``: the rig's topics off Zenoh into an MCAP file (Foxglove and ``ros2 bag`` read it).

It listens to the estimator's states and the servo commands on the keys the
``--ros-*`` names give (bridge or rmw_zenoh), and writes every sample's CDR
as it arrived, with its arrival time (the format: common/ros/mcap.py),
until Ctrl-C, SIGTERM or ``--duration``. Then it prints one JSON line: the
messages written per topic. ``labyrinth replay`` plays the file back;
``labyrinth augment --run FILE.mcap`` makes the offline tube from it.
"""
from __future__ import annotations

import argparse
import json
import time

from deploy import net, options


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("record", help="record the rig's ROS 2 topics into an MCAP file", description=__doc__)
    p.add_argument("--out", required=True, metavar="FILE.mcap", help="MCAP file to write (replaced if it exists)")
    p.add_argument("--duration", type=options.positive_float, metavar="S",
                   help="stop after this many seconds (default: at Ctrl-C or SIGTERM)")
    net.add_transport(p)
    options.RosOptions.add(p, with_rig=False)
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from deploy.ros_bag import Recorder, rig_topics

    end = None if args.duration is None else time.monotonic() + args.duration
    with rig_topics(args) as (session, names, stop):
        with Recorder(session, names, args.out) as recorder:
            while not stop.is_set() and (end is None or time.monotonic() < end):
                stop.wait(0.5 if end is None else min(0.5, max(0.0, end - time.monotonic())))
    counts = recorder.counts
    print(json.dumps({"out": str(args.out), "messages": counts}), flush=True)
    return 0
