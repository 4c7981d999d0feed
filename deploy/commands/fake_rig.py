"""``labyrinth fake-rig``: a CyberRunner without a board, for trying ``--rig ros`` with no hardware.

It runs the simulated rig behind exactly the real rig's ROS 2 interface over
Zenoh (``actors/ros/fake_cyberrunner.py``): StateEstimateSub (or the type
``--ros-state-type`` names) on the estimator's topic at the camera's rate,
DynamixelVel heard on the driver's, the DynamixelReset service, in the key
format ``--ros-keys`` names. It runs until
Ctrl-C or SIGTERM and prints what it served as JSON.
"""
from __future__ import annotations

import argparse
import json
import threading

from actors.ros.fake_cyberrunner import CLOCKS
from deploy import net, options, supervision
from deploy.roles import FakeRigOptions


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fake-rig", help="serve the simulated rig over the real rig's ROS 2 interface (no hardware)",
                       description=__doc__)
    options.add_layout(p)
    p.add_argument("--seed", type=options.non_negative_int, default=0, help="seed of the first episode (default: 0)")
    p.add_argument("--clock", choices=CLOCKS, default="realtime",
                   help="realtime: the camera's rate, commands held (a board); lockstep: one step per command "
                        "(default: realtime)")
    options.add_settings(p, FakeRigOptions)
    net.add_transport(p)
    options.add_rig(p)
    options.RosOptions.add(p)
    supervision.add_flag(p)
    p.set_defaults(handler=lambda args: main(options.handed(p, args) or FakeRigOptions.from_args(args)))


def main(o: FakeRigOptions) -> int:
    from actors.ros.fake_cyberrunner import FakeCyberRunner
    from common import layout as layouts
    from common.wire.transport import open_session

    board = layouts.load(o.layout)
    stop = threading.Event()
    net.stop_on_signals(stop)
    session = open_session(o.transport)
    try:
        with FakeCyberRunner(session, board, o.rig, o.ros, seed=o.seed, clock=o.clock) as rig:
            print(json.dumps({"fake_rig": board.name, "keys": o.ros.keys, "states": o.ros.names.state_key,
                              "commands": o.ros.names.command_key, "clock": o.clock}), flush=True)
            with supervision.watch(session, o.supervisor, stop):
                while not stop.wait(0.5):
                    pass
            served = {"episodes": rig.episodes, "states_published": rig.published, "commands_received": len(rig.commands),
                      "rejected": rig.rejected}
    finally:
        session.close()
    print(json.dumps(served), flush=True)
    return 0
