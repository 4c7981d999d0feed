"""``labyrinth fake-rig``: a CyberRunner without a board, for trying ``--rig ros`` with no hardware.

It runs the simulated rig behind exactly the real rig's ROS 2 interface over
Zenoh (``actors/fake_cyberrunner.py``): StateEstimate on the estimator's
topic at the camera's rate, DynamixelVel heard on the driver's, the
DynamixelReset service, in the key format ``--ros-keys`` names. It runs until
Ctrl-C or SIGTERM and prints what it served as JSON.
"""
from __future__ import annotations

import argparse
import json
import threading

from actors.fake_cyberrunner import CLOCKS
from deploy import net, options, supervision


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fake-rig", help="serve the simulated rig over the real rig's ROS 2 interface (no hardware)",
                       description=__doc__)
    options.add_layout(p)
    p.add_argument("--seed", type=options.non_negative_int, default=0, help="seed of the first episode (default: 0)")
    p.add_argument("--clock", choices=CLOCKS, default="realtime",
                   help="realtime: the camera's rate, commands held (a board); lockstep: one step per command "
                        "(default: realtime)")
    net.add_transport(p)
    options.add_rig(p)
    options.RosOptions.add(p)
    supervision.add_flag(p)
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from actors.fake_cyberrunner import FakeCyberRunner
    from common.transport import open_session

    board = options.load_layout(args)
    ros_cfg = options.RosOptions.from_args(args).config()
    stop = threading.Event()
    net.stop_on_signals(stop)
    session = open_session(net.transport_config(args))
    try:
        with FakeCyberRunner(session, board, options.rig_config(args), ros_cfg, seed=args.seed, clock=args.clock) as rig:
            print(json.dumps({"fake_rig": board.name, "keys": ros_cfg.keys, "states": ros_cfg.names.state_publish_key,
                              "commands": ros_cfg.names.command_key, "clock": args.clock}), flush=True)
            with supervision.watch(session, args.supervisor, stop):
                while not stop.wait(0.5):
                    pass
            served = {"episodes": rig.episodes, "states_published": rig.published, "commands_received": len(rig.commands),
                      "rejected": rig.rejected}
    finally:
        session.close()
    print(json.dumps(served), flush=True)
    return 0
