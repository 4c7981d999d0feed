"""``labyrinth actor --rig ros`` as a process against the fake rig: Ctrl-C, SIGTERM and SIGHUP end it within seconds,
and the last command the rig hears is zero velocity."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from actors.ros.fake_cyberrunner import FakeCyberRunner
from actors.sim.presets import preset
from actors.ros.config import RosRigConfig
from common import layout as layouts
from common.wire.transport import TransportConfig, open_session, router_config
from deploy.net import free_port
from tests.waiting import wait_until


@pytest.mark.slow  # the second lane: keeps the default run near 3 minutes
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_the_last_command_after_a_signal_is_zero_velocity(sig):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(router_config(endpoint))
    session = open_session(TransportConfig(connect=(endpoint,)))
    board = layouts.load("test")
    ros = RosRigConfig(keys="rmw_zenoh")
    proc = None
    try:
        with FakeCyberRunner(session, board, preset("real"), ros, seed=2, clock="realtime") as fake:
            proc = subprocess.Popen(
                [sys.executable, "-m", "deploy.cli", "actor", "--rig", "ros", "--ros-keys", "rmw_zenoh", "--ros-settle-frames",
                 "3", "--layout", "test", "--run-id", "sig", "--connect", endpoint],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            def driving() -> bool:  # the random network's commands
                assert proc.poll() is None, proc.stderr.read()
                return sum(v.any() for _, v in fake.commands) >= 20

            wait_until(driving, "20 non-zero commands from the actor", timeout_s=60, every_s=0.05)
            signalled = time.monotonic()
            proc.send_signal(sig)
            out, err = proc.communicate(timeout=15)
            ended = time.monotonic()
            # The behaviour under test is what comes last: the actor has exited, and a command still on its way
            # (in the router, in the fake rig's queue) arrives within this; none may follow the zero.
            time.sleep(0.2)
            commands = list(fake.commands)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        session.close()
        router.close()
    assert proc.returncode == 0, err
    assert ended - signalled < 5.0
    last_time, last = commands[-1]
    assert not last.any(), f"the last command was {last}, not zero"
    assert last_time > signalled
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["rig"]["bad_commands"] == 0
    assert summary["totals"]["dropped"] > 0  # no labeller listened: its states were dropped, counted
    assert np.isfinite([v for _, v in commands]).all()
