"""``labyrinth bench rig``: the physical rig's real-time loop at the camera's rate, through the fake CyberRunner.

A router runs in this process; ``labyrinth fake-rig --clock realtime`` runs in
a process of its own (its simulator must not share this loop's interpreter),
publishing StateEstimate at 55 Hz and holding the last command, as a board
does. This process drives it through :class:`~actors.ros_rig.RosRig` with a
network for ``--seconds``, episodes one after another (the reset service
between them), and prints per control step:

* ``state_age_ms``: from the state's source timestamp (rmw_zenoh's
  attachment; with the bridge's keys, from its arrival) to the step that acts
  on it;
* ``inference_us``: the network's command for the state;
* ``send_us``: encoding and putting the command;
* ``frames_missed``: camera frames the loop did not act on, of ``frames``
  the camera sent while an episode ran;
* ``inference_back_to_back_us``: the same network on the same states, one
  call after another with no wait between: the ratio to ``inference_us``
  is what waiting 18 ms for each frame costs (cold caches, a core that
  slowed down), measured in the same sitting.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from deploy.options import RigOptions, add_layout, positive_float, write_settings


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rig", help="the physical rig's real-time loop through the fake CyberRunner", description=__doc__)
    add_layout(p)
    p.add_argument("--seconds", type=positive_float, default=60.0, help="how long to drive (default: 60)")
    p.add_argument("--model", metavar="MODEL", help="the network to drive with (default: a random one)")
    p.add_argument("--keys", choices=("bridge", "rmw_zenoh"), default="rmw_zenoh",
                   help="the key format (default: rmw_zenoh, whose attachment gives the state's source time)")
    RigOptions.add(p)
    p.set_defaults(handler=main)


class Tally:
    """The Reporter's place for the rig's loop: its samples, kept for the figures (its counts are the rig's own,
    :meth:`RosRig.stats`)."""

    def __init__(self) -> None:
        self.samples: dict[str, list[float]] = {}

    def count(self, name: str, by: float = 1) -> None:
        pass

    def sample(self, name: str, value: float) -> None:
        self.samples.setdefault(name, []).append(value)


def _figures(values, scale: float = 1.0, digits: int = 3) -> dict:
    a = np.asarray(values, dtype=float) * scale
    if not len(a):
        return {}
    return {"median": round(float(np.median(a)), digits), "p99": round(float(np.percentile(a, 99)), digits),
            "max": round(float(a.max()), digits), "n": int(len(a))}


def main(args: argparse.Namespace) -> int:
    from actors.policy import NetworkController
    from actors.rig_actor import initial_policy
    from actors.ros_config import RosRigConfig
    from actors.ros_rig import RosRig
    from actors.threads import limit_blas_threads
    from common import layout as layouts, metrics as m, modelfile
    from common.roles import StepContext
    from common.transport import TransportConfig, open_session, router_config
    from deploy.net import free_port

    limit_blas_threads(1)
    sys.setswitchinterval(0.0005)
    board = layouts.load(args.layout)
    rig_cfg = RigOptions.from_args(args).config()
    policy = (modelfile.load(args.model, board=board.name) if args.model else
              initial_policy(board.name, half_extent=board.half_extent, tilt_max=rig_cfg.model.tilt_max, seed=0))
    controller = NetworkController(policy, layout=board)
    ros = RosRigConfig(keys=args.keys, settle_frames=10)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(router_config(endpoint))
    handed = Path(tempfile.mkdtemp(prefix="bench-rig-"))
    settings = write_settings(handed / "fake-rig.json", rig=rig_cfg, ros=ros)  # the fake rig serves what RosRig reads
    fake = subprocess.Popen([sys.executable, "-m", "deploy.cli", "fake-rig", "--layout", board.name, "--clock", "realtime",
                             "--connect", endpoint, "--settings", str(settings)],
                            stdout=subprocess.PIPE, text=True)
    tally, inference, steps, episodes, seen = Tally(), [], 0, 0, []
    try:
        fake.stdout.readline()  # its first line: serving
        session = open_session(TransportConfig(connect=(endpoint,)))
        try:
            with RosRig(session, board, rig_cfg, ros, reporter=tally) as rig:
                started = time.monotonic()
                while time.monotonic() - started < args.seconds:
                    obs = rig.reset(episodes)
                    controller.reset(episodes)
                    episodes += 1
                    while obs.running[0] and time.monotonic() - started < args.seconds:
                        context = StepContext(obs.step, int(obs.waypoint[0]), episodes)
                        seen.append((obs.estimate[0].copy(), context))
                        t0 = time.perf_counter()
                        u = controller.act(obs.estimate[0], context)
                        inference.append(time.perf_counter() - t0)
                        obs = rig.step(u)
                        steps += 1
                driven_s = time.monotonic() - started
                stats = rig.stats()
        finally:
            session.close()
    finally:
        fake.terminate()
        try:
            fake.wait(timeout=10)
        except subprocess.TimeoutExpired:
            fake.kill()
            fake.wait()
        router.close()
        shutil.rmtree(handed, ignore_errors=True)
    missed = stats["frames_missed"]
    controller.reset(0)
    back_to_back = []
    for state, context in seen:
        t0 = time.perf_counter()
        controller.act(state, context)
        back_to_back.append(time.perf_counter() - t0)
    print(json.dumps({
        "layout": board.name, "keys": args.keys, "control_hz": rig_cfg.control_hz, "seconds": round(driven_s, 1),
        "episodes": episodes, "steps": steps, "steps_per_s": round(steps / driven_s, 2),
        "state_age_ms": _figures(tally.samples.get(m.STATE_AGE_MS, [])),
        "inference_us": _figures(inference, 1e6, 1), "inference_back_to_back_us": _figures(back_to_back, 1e6, 1),
        "send_us": _figures(tally.samples.get(m.SEND_MS, []), 1e3, 1),
        "frames": steps + missed, "frames_missed": missed, "watchdog_stops": stats["watchdog_stops"],
        "refused": stats["refused"], "inference": controller.describe().get("inference"),
    }))
    return 0
