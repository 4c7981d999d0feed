"""``labyrinth replay``: a recording of the rig's topics played back onto Zenoh, with its timing.

Each message's bytes go out on the key a rig publishes on (the ``--ros-*``
names; rmw_zenoh keys get rmw_zenoh's attachment), as far apart as they were
recorded, divided by ``--rate``. By default only the states: an actor
listening (``labyrinth actor --rig ros --ros-reset none``) then drives the recorded run's
sensing, and ``labyrinth record`` beside it shows its commands, to compare
with the recorded ones. ``--topics all`` replays the commands too. It waits
up to ``--wait`` seconds for a subscriber to the states first, then prints
one JSON line: the messages published per topic.
"""
from __future__ import annotations

import argparse
import json

from deploy import net, options


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="play a recording of the rig's ROS 2 topics back onto Zenoh", description=__doc__)
    p.add_argument("file", metavar="FILE.mcap", help="recording to play (`labyrinth record`, or `ros2 bag record -s mcap`)")
    p.add_argument("--rate", type=options.positive_float, default=1.0, metavar="X",
                   help="speed factor: 2 plays twice as fast (default: 1)")
    p.add_argument("--topics", choices=("state", "all"), default="state",
                   help="state: the estimator's states only (an actor makes the commands); all: the commands too "
                        "(default: state)")
    p.add_argument("--wait", type=options.non_negative_float, default=30.0, metavar="S",
                   help="wait this long for a subscriber to the states before playing; 0 plays at once (default: 30)")
    net.add_transport(p)
    options.RosOptions.add(p, with_rig=False)
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from deploy.ros_bag import replay, rig_topics

    with rig_topics(args) as (session, names, stop):
        counts = replay(session, args.file, names, topics=args.topics, rate=args.rate, stop=stop, wait_s=args.wait)
    print(json.dumps({"file": str(args.file), "published": counts, "stopped": stop.is_set()}), flush=True)
    return 0
