"""Digests of seeded episodes, to prove that the ``nominal`` rig reproduces the
simulator as it was before the realism of issue 9 (commit b32da96).

``python -m tests.actors.golden`` prints the digests as JSON; the figures in
``golden_nominal.json`` were written by it at b32da96, before any change.
Each digest is a SHA-256 over the float64 bytes of every step's true state,
state estimate and command, so any change in any bit of an episode shows.
"""
from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

from common import layout as layouts
from common.roles import StepContext

GOLDEN = Path(__file__).with_name("golden_nominal.json")

CASES = (
    # (name, board, controller, seeds, timeout_s)
    ("baseline-test", "test", "baseline", (0, 1, 2), None),
    ("baseline-brio", "brio", "baseline", (0,), 20.0),
    ("mpc-ideal-test", "test", "mpc-ideal", (0, 1), None),
    ("mpc-realistic-clock-test", "test", "mpc-realistic-clock", (0,), None),
)
VECTOR_CASE = ("baseline-test-x8", "test", 8, 3, 300)  # name, board, balls, seed, steps


def _controller(kind: str, board, cfg):
    if kind == "baseline":
        from actors.baseline import BaselineController

        return BaselineController(board, cfg.model)
    from labeler.expert import Expert
    from labeler.policy import MpcPolicy

    timing = "ideal" if kind == "mpc-ideal" else "realistic"
    return MpcPolicy(Expert(board, cfg.model, dt=cfg.dt), timing=timing)


class FakeClock:
    """A ``time`` stand-in whose ``perf_counter`` advances ``tick`` seconds per call,
    so that the realistic MPC timing (measured solve times) becomes reproducible."""

    def __init__(self, tick: float = 0.004):
        self.now, self.tick = 0.0, tick

    def perf_counter(self) -> float:
        self.now += self.tick
        return self.now


def install_fake_clocks():
    """Install a :class:`FakeClock` in each of the labeller's timed modules; returns an undo."""
    import labeler.condensed
    import labeler.expert
    import labeler.nmpc

    modules = (labeler.condensed, labeler.expert, labeler.nmpc)
    saved = [m.time for m in modules]
    for m in modules:
        m.time = FakeClock()

    def undo():
        for m, t in zip(modules, saved):
            m.time = t

    return undo


def episode_digest(rig, controller, seed: int) -> dict:
    """Run one single-ball episode step by step and digest everything it produced."""
    digest = hashlib.sha256()
    obs = rig.reset(seed)
    controller.reset(seed)
    digest.update(np.ascontiguousarray(rig.true_state, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(obs.estimate, dtype=np.float64).tobytes())
    while obs.running[0]:
        u = np.asarray(controller.act(obs.estimate[0], StepContext(obs.step, int(obs.waypoint[0]), seed)), dtype=np.float64)
        obs = rig.step(u)
        for part in (u, rig.true_state, obs.estimate):
            digest.update(np.ascontiguousarray(part, dtype=np.float64).tobytes())
    return {"seed": seed, "status": str(obs.status[0]), "steps": int(obs.step),
            "waypoint": int(obs.waypoint[0]), "sha256": digest.hexdigest()}


def vector_digest(rig, controller, seed: int, steps: int) -> dict:
    """``steps`` control steps of a vectorised rig driven by the baseline's batch law."""
    digest = hashlib.sha256()
    obs = rig.reset(seed)
    for _ in range(steps):
        u = controller.act_batch(obs.estimate, obs.waypoint, obs.step)
        obs = rig.step(u)
        for part in (u, rig.true_state, obs.estimate):
            digest.update(np.ascontiguousarray(part, dtype=np.float64).tobytes())
    return {"seed": seed, "statuses": [str(s) for s in obs.status], "sha256": digest.hexdigest()}


def compute(make_config, cases=CASES, vector=True) -> dict:
    """Digests of every case, with the rig built from ``make_config(timeout_s)``."""
    import dataclasses

    from actors.baseline import BaselineController
    from actors.rig import SimRig

    out = {}
    for name, board_name, kind, seeds, timeout in cases:
        board = layouts.load(board_name)
        cfg = make_config()
        if timeout is not None:
            cfg = dataclasses.replace(cfg, timeout_s=timeout)
        rig = SimRig(board, cfg)
        controller = _controller(kind, board, cfg)
        undo = install_fake_clocks() if kind == "mpc-realistic-clock" else (lambda: None)
        try:
            out[name] = [episode_digest(rig, controller, s) for s in seeds]
        finally:
            undo()
    if vector:
        name, board_name, n, seed, steps = VECTOR_CASE
        board = layouts.load(board_name)
        cfg = make_config()
        out[name] = vector_digest(SimRig(board, cfg, n=n), BaselineController(board, cfg.model), seed, steps)
    return out


if __name__ == "__main__":
    from actors.rig_config import RigConfig

    json.dump(compute(RigConfig), sys.stdout, indent=1)
    print()
