"""``labyrinth bench rig``: the physical rig's real-time loop at the camera's rate, through the fake CyberRunner.

As on a rig, three processes meet: a Zenoh router (``labyrinth router``, in
the place of the rig computer's ``zenohd`` or bridge), ``labyrinth fake-rig
--clock realtime`` (the board: StateEstimate at 55 Hz, the last command
held) and this one, the actor, a client of the router. This process drives
the board through :class:`~actors.ros.rig.RosRig` with a network for
``--seconds``, episodes one after another (the reset service between them),
and prints per control step:

* ``state_age_ms``: from the state's source timestamp (rmw_zenoh's
  attachment; with the bridge's keys, from its arrival) to the step that acts
  on it;
* ``control_us``: the controller's whole step for the state, in two parts:
  ``inputs_us``, the network's inputs from the estimate (the path ahead,
  the nearest holes), and ``inference_us``, the network on them;
* ``send_us``: encoding and putting the command;
* ``frames_missed``: camera frames the loop did not act on, of ``frames``
  the camera sent while an episode ran;
* ``ended``: how the episodes ended (``running`` for the one cut at the
  end); in a fall the ball is not seen, and the watchdog's stop after
  ``watchdog_frames`` frames of it is counted in ``watchdog_stops``;
* ``back_to_back``: the same three on the same states, one call after
  another with no wait between, after the run: the ratio to the loop's is
  what waiting for each frame costs (cold caches, a core that slowed down,
  the other processes' work at the frame's time), in the same sitting.

With ``--warm-ms`` (RosRigConfig's ``warm_ms``) the loop wakes that long
before each frame is due and rehearses its step until the frame comes
(:mod:`actors.ros.frame_wait`); ``--warm-ms 0`` sleeps until each frame.
"""
from __future__ import annotations

import argparse
import collections
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from actors.ros.config import RosRigConfig
from deploy.errors import UsageError
from deploy.options import SETTINGS_FLAG, RigOptions, add_layout, non_negative_float, positive_float, write_settings


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rig", help="the physical rig's real-time loop through the fake CyberRunner", description=__doc__)
    add_layout(p)
    p.add_argument("--seconds", type=positive_float, default=60.0, help="how long to drive (default: 60)")
    p.add_argument("--model", metavar="MODEL", help="the network to drive with (default: a random one)")
    p.add_argument("--keys", choices=("bridge", "rmw_zenoh"), default="rmw_zenoh",
                   help="the key format (default: rmw_zenoh, whose attachment gives the state's source time)")
    p.add_argument("--warm-ms", type=non_negative_float, default=RosRigConfig.warm_ms, metavar="MS",
                   help="wake this long before each frame and rehearse the step until it comes; 0 sleeps until the "
                        f"frame (default: {RosRigConfig.warm_ms})")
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


def act_timed(controller, state: np.ndarray, context) -> tuple[np.ndarray, float, float]:
    """:meth:`NetworkController.act` in its two parts, each timed: its command, the inputs' and the network's s."""
    t0 = time.perf_counter()
    x = controller.inputs(state, context.waypoint)
    t1 = time.perf_counter()
    u = controller.path(x)
    return u.astype(np.float64), t1 - t0, time.perf_counter() - t1


def _parts(timed: list[tuple[float, float]]) -> dict:
    a = np.asarray(timed, dtype=float).reshape(-1, 2)
    return {"control_us": _figures(a.sum(axis=1), 1e6, 1), "inputs_us": _figures(a[:, 0], 1e6, 1),
            "inference_us": _figures(a[:, 1], 1e6, 1)}


def _stop(process: subprocess.Popen) -> None:
    process.terminate()
    try:
        process.wait(timeout=10)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def main(args: argparse.Namespace) -> int:
    from actors.policy import NetworkController
    from actors.rig_actor import initial_policy
    from actors.ros.rig import RosRig
    from actors.threads import limit_blas_threads
    from common import layout as layouts
    from common.wire import metrics as m
    from common.files import modelfile
    from common.roles import StepContext
    from common.wire.transport import TransportConfig, open_session
    from deploy.net import free_port

    limit_blas_threads(1)
    sys.setswitchinterval(0.0005)
    board = layouts.load(args.layout)
    rig_cfg = RigOptions.from_args(args).config()
    policy = (modelfile.load(args.model, board=board.name) if args.model else
              initial_policy(board.name, half_extent=board.half_extent, tilt_max=rig_cfg.model.tilt_max, seed=0))
    controller = NetworkController(policy, layout=board)
    try:
        ros = RosRigConfig(keys=args.keys, settle_frames=10, warm_ms=args.warm_ms)
    except ValueError as exc:
        raise UsageError(f"bench rig: {exc}") from None
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    handed = Path(tempfile.mkdtemp(prefix="bench-rig-"))
    from deploy.roles import FakeRigOptions, RouterOptions

    started_with = {  # each child handed its whole options in a file, as labyrinth dagger's launcher does
        "router": RouterOptions.on(endpoint),
        "fake-rig": FakeRigOptions(layout=board.name, rig=rig_cfg, ros=ros, clock="realtime",  # serves what RosRig reads
                                   transport=TransportConfig(connect=(endpoint,))),
    }
    tally, timed, steps, episodes, seen, ended = Tally(), [], 0, 0, [], collections.Counter()
    processes = []
    try:
        for command, handed_options in started_with.items():
            settings = write_settings(handed / f"{command}.json", command, handed_options)
            processes.append(subprocess.Popen([sys.executable, "-m", "deploy.cli", command, SETTINGS_FLAG, str(settings)],
                                              stdout=subprocess.PIPE, text=True))
            if not processes[-1].stdout.readline():  # its first line: listening, then serving
                raise UsageError(f"bench rig: `labyrinth {command}` ended before it started (its log is above)")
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
                        u, inputs_s, network_s = act_timed(controller, obs.estimate[0], context)
                        timed.append((inputs_s, network_s))
                        obs = rig.step(u, rehearse=controller.rehearsal(obs.estimate[0], context))
                        steps += 1
                    ended[str(obs.status[0])] += 1
                driven_s = time.monotonic() - started
                stats = rig.stats()
        finally:
            session.close()
    finally:
        for process in reversed(processes):
            _stop(process)
        shutil.rmtree(handed, ignore_errors=True)
    missed = stats["frames_missed"]
    controller.reset(0)
    back_to_back = [act_timed(controller, state, context)[1:] for state, context in seen]
    print(json.dumps({
        "layout": board.name, "keys": args.keys, "control_hz": rig_cfg.control_hz, "warm_ms": ros.warm_ms, "seconds": round(driven_s, 1),
        "episodes": episodes, "ended": dict(ended), "steps": steps, "steps_per_s": round(steps / driven_s, 2),
        "state_age_ms": _figures(tally.samples.get(m.STATE_AGE_MS, [])),
        **_parts(timed), "back_to_back": _parts(back_to_back),
        "send_us": _figures(tally.samples.get(m.SEND_MS, []), 1e3, 1),
        "frames": steps + missed, "frames_missed": missed, "watchdog_stops": stats["watchdog_stops"],
        "refused": stats["refused"], "inference": controller.describe().get("inference"),
    }))
    return 0
