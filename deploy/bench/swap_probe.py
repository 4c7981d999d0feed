"""The receiving end of ``bench pipeline``'s weight push: a rig actor's loop that swaps networks in.

``python -m deploy.bench.swap_probe ENDPOINT RUN LAYOUT PUSHES`` drives the
rig with a 2x1024 network as fast as it can, takes every Weights message
through the actor's own :class:`actors.rig_actor.PolicySlot` (decoded and
checked on Zenoh's thread, swapped between two control steps), and prints
JSON: publish-to-swap latency, and the control step in the 100 ms after each
swap against the rest.
"""
from __future__ import annotations

import json
import sys
import time

import numpy as np

from actors.sim.rig import SimRig
from actors.rig_actor import PolicySlot, initial_policy
from common import layout as layouts
from common import wire
from common.wire.keys import Keys
from common.wire.messages import Weights
from common.roles import StepContext
from common.wire.transport import Bus, TransportConfig

WINDOW_S = 0.1


def main(argv: list[str]) -> int:
    from deploy.net import SWITCH_INTERVAL_S

    sys.setswitchinterval(SWITCH_INTERVAL_S)  # as the actor runs
    endpoint, run, layout_name, pushes = argv[0], argv[1], argv[2], int(argv[3])
    board = layouts.load(layout_name)
    rig = SimRig(board)
    slot = PolicySlot(initial_policy(board.name, half_extent=board.half_extent, tilt_max=rig.config.model.tilt_max, seed=0),
                      board=board.name, inference="numpy-incremental")
    keys = Keys(run)
    steps, swaps, lags = [], [], []
    with Bus.open(TransportConfig(connect=(endpoint,)), keys, role="actor", process="swap-probe") as bus:
        bus.subscribe(keys.weights, wire.Decoder(Weights), slot.offer)
        deadline = time.monotonic() + 60
        obs = rig.reset(0)
        while len(swaps) < pushes and time.monotonic() < deadline:
            t0 = time.perf_counter()
            swapped = slot.swap()
            if swapped is not None:
                swaps.append(t0)
                lags.append(swapped[1] * 1e3)
                slot.current.reset(0)
            u = slot.current.act(obs.estimate[0], StepContext(obs.step, int(obs.waypoint[0]), 0))
            obs = rig.step(u)
            steps.append((t0, (time.perf_counter() - t0) * 1e3))
            if not obs.running[0]:
                obs = rig.reset(len(steps))
        t_end = time.perf_counter()
        while time.perf_counter() - t_end < WINDOW_S:  # the window after the last swap
            t0 = time.perf_counter()
            obs = rig.step(slot.current.act(obs.estimate[0], StepContext(obs.step, int(obs.waypoint[0]), 0)))
            steps.append((t0, (time.perf_counter() - t0) * 1e3))
            if not obs.running[0]:
                obs = rig.reset(len(steps))
    t = np.array([s[0] for s in steps])
    ms = np.array([s[1] for s in steps])
    near = np.zeros(len(t), bool)
    for s in swaps:
        near |= (t >= s) & (t < s + WINDOW_S)
    stat = lambda v: {"median": round(float(np.median(v)), 4), "p99": round(float(np.percentile(v, 99)), 4)}  # noqa: E731
    print(json.dumps({
        "weight_push_ms": {"median": round(float(np.median(lags)), 2), "max": round(float(np.max(lags)), 2)} if lags else None,
        "swaps": len(swaps),
        "control_ms_swap": stat(ms[near]) if near.any() else None,
        "control_ms_steady": stat(ms[~near]),
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
