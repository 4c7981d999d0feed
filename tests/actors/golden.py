"""Recorded seeded episodes, to prove that the ``nominal`` rig reproduces the
simulator as it was before the realism of issue 9 (commit b32da96).

An episode is compared, not hashed: its status, step count and last waypoint
must be equal, and every ``STRIDE``-th row of true state, state estimate and
command (and the last row) must lie within :data:`TOLERANCE` of the
recording. A hash over float64 bits told CPUs apart, not physics: the last
bits of a step depend on the SIMD and BLAS kernels numpy picks (the same
b32da96 code gave other digests on another CPU of the same kind).

``python -m tests.actors.golden --commit C > tests/actors/golden_nominal.json``
writes the recording. The one in the repository was written by b32da96's own
simulator (its worktree on this file's commit's machine), and the current
``nominal`` preset reproduced it there bit for bit; its statuses, steps and
waypoints are those of the digests recorded at b32da96 on another CPU.
"""
from __future__ import annotations

import argparse
import json
import platform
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
STRIDE = 10
"""Rows kept per recorded step: every STRIDE-th, and the last."""

TOLERANCE = {"state": 1e-9, "command": 1e-7}
"""Largest absolute difference allowed per value: m, m/s and rad for true state and estimate; rad/s for commands.

Measured on one CPU (AMD EPYC, X86_V3), the same code under other kernels
(``OPENBLAS_CORETYPE`` Sandybridge and Nehalem, ``NPY_DISABLE_CPU_FEATURES=X86_V3``)
moved states by at most 5e-15 and the MPC's commands by at most 2.3e-13 over
whole episodes: the bounds leave about five orders of magnitude for CPUs with
other fused operations. A physics change shows far above them: gravity 1e-6
relative off moves the baseline episodes' states by about 1e-7 (the tests
break it on purpose)."""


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
        self.now, self.cpu, self.tick = 0.0, 0.0, tick

    def perf_counter(self) -> float:
        self.now += self.tick
        return self.now

    def thread_time(self) -> float:
        """CPU time, on a clock of its own (reading it leaves ``perf_counter``'s readings as they were)."""
        self.cpu += self.tick
        return self.cpu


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


def _row(u, rig, obs) -> list[float]:
    return [float(v) for part in (rig.true_state, obs.estimate, u) for v in np.ravel(part)]


def _kept(rows: list) -> list:
    return rows[::STRIDE] + ([rows[-1]] if (len(rows) - 1) % STRIDE else [])


def episode_record(rig, controller, seed: int) -> dict:
    """Run one single-ball episode step by step; its outcome and its kept rows."""
    obs = rig.reset(seed)
    controller.reset(seed)
    rows = [_row(np.zeros(2), rig, obs)]
    while obs.running[0]:
        u = np.asarray(controller.act(obs.estimate[0], StepContext(obs.step, int(obs.waypoint[0]), seed)), dtype=np.float64)
        obs = rig.step(u)
        rows.append(_row(u, rig, obs))
    return {"seed": seed, "status": str(obs.status[0]), "steps": int(obs.step),
            "waypoint": int(obs.waypoint[0]), "rows": _kept(rows)}


def vector_record(rig, controller, seed: int, steps: int) -> dict:
    """``steps`` control steps of a vectorised rig driven by the baseline's batch law."""
    obs = rig.reset(seed)
    rows = []
    for _ in range(steps):
        u = controller.act_batch(obs.estimate, obs.waypoint, obs.step)
        obs = rig.step(u)
        rows.append(_row(u, rig, obs))
    return {"seed": seed, "statuses": [str(s) for s in obs.status], "rows": _kept(rows)}


def compute(make_config, cases=CASES, vector=True) -> dict:
    """Records of every case, with the rig built from ``make_config()`` (its timeout set per case)."""
    import dataclasses

    from actors.baseline import BaselineController
    from actors.sim.rig import SimRig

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
            out[name] = [episode_record(rig, controller, s) for s in seeds]
        finally:
            undo()
    if vector:
        name, board_name, n, seed, steps = VECTOR_CASE
        board = layouts.load(board_name)
        cfg = make_config()
        out[name] = vector_record(SimRig(board, cfg, n=n), BaselineController(board, cfg.model), seed, steps)
    return out


def differences(got: dict, recorded: dict) -> list[str]:
    """What differs between a computed and a recorded episode (empty when they agree within TOLERANCE)."""
    out = [f"{key}: {got.get(key)!r} != recorded {recorded[key]!r}"
           for key in ("seed", "status", "steps", "waypoint", "statuses") if key in recorded and got.get(key) != recorded[key]]
    if out:
        return out
    a, b = np.asarray(got["rows"], dtype=np.float64), np.asarray(recorded["rows"], dtype=np.float64)
    if a.shape != b.shape:
        return [f"rows of shape {a.shape} != recorded {b.shape}"]
    n_cmd = 2 * (a.shape[1] // 14)  # every row: true state and estimate (6 per ball each), then 2 commands per ball
    diff = np.abs(a - b)
    for part, cols in (("state", slice(0, a.shape[1] - n_cmd)), ("command", slice(a.shape[1] - n_cmd, None))):
        worst = float(np.max(diff[:, cols])) if diff[:, cols].size else 0.0
        if not worst <= TOLERANCE[part]:  # NaN fails too
            row = int(np.argmax(np.max(diff[:, cols], axis=1)))
            out.append(f"{part} differs by {worst:.3g} > {TOLERANCE[part]:g} (worst at kept row {row}, about step {row * STRIDE})")
    return out


def _main(argv: list[str]) -> None:
    from actors.sim.config import RigConfig

    p = argparse.ArgumentParser(description="Write the recording of the golden episodes as JSON on stdout.")
    p.add_argument("--commit", required=True, help="the commit whose simulator is recorded")
    args = p.parse_args(argv)
    import actors

    if Path(actors.__file__).with_name("presets.py").exists():
        from actors.sim import presets

        make = lambda: presets.NOMINAL  # noqa: E731 - the nominal preset where it exists
    else:
        make = RigConfig  # before the presets (b32da96), the rig's defaults were the nominal rig
    doc = {"recorded": {"commit": args.commit, "machine": platform.processor() or platform.machine(),
                        "numpy": np.__version__, "stride": STRIDE,
                        "row": "true state, estimate (6 each per ball), command (2 per ball)"},
           "cases": compute(make)}
    json.dump(doc, sys.stdout, separators=(",", ":"))
    print()


if __name__ == "__main__":
    _main(sys.argv[1:])
