"""The expert's label does not depend on how busy the machine is.

The same visited states, labelled in the same order with the same warm
starts, once alone on a core and once beside two busy loops pinned to that
core, must give identical commands and identical provenance (solver, status,
iterations, warm start). The solve's limit is set at 2.2 times the slowest
solve's CPU time on the quiet core (bounded above by its wall time and by its
label's CPU time): a limit on wall time (which three busy
loops about quadruple) would fail solves under load and hand them to the retry
and the fallback; a limit on CPU time does not move as far (sharing a core's
caches with busy loops adds some CPU time: at 1.3 times, one warm solve of 40
went over in a CI run, and at 1.7 times one did in a fresh-clone CI run on
2026-12-24, retried cold: the same command, one iteration more).
"""
from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from actors.sim import presets
from actors.baseline import BaselineController
from actors.sim.rig import SimRig
from common import config
from common.roles import StepContext
from labeler.config import ExpertConfig
from labeler.expert import Expert
from tests.labeler.test_kernels import avx2_build_or_skip

BURN = "import time\nend = time.monotonic() + {seconds}\nprint('busy', flush=True)\nwhile time.monotonic() < end:\n    pass\n"


def _visited(board, n: int) -> np.ndarray:
    """``n`` consecutive state estimates of a baseline episode on the realistic rig (time successors)."""
    rig = SimRig(board, presets.REAL)
    controller = BaselineController(board, presets.REAL.model)
    obs = rig.reset(3)
    controller.reset(3)
    states = []
    while obs.running[0] and len(states) < n:
        states.append(obs.estimate[0].copy())
        obs = rig.step(controller.act(obs.estimate[0], StepContext(obs.step, int(obs.waypoint[0]), 3)))
    return np.asarray(states)


def _label_all(expert: Expert, states: np.ndarray) -> list:
    expert.forget()
    out = []
    for step, state in enumerate(states):
        c0 = time.thread_time()
        label = expert.label(state, StepContext(step, 0, 7))
        cpu_ms = (time.thread_time() - c0) * 1e3
        out.append((None if label.commands is None else tuple(label.commands), label.solver, label.status,
                    label.iterations, label.warm, label.nmpc_ms, cpu_ms))
    return out


def _solve_cpu_bound(row) -> float:
    """At least the CPU time of a label's solves (ms): the smaller of their wall time and the label's CPU time."""
    return min(row[5], row[6])


@pytest.fixture
def one_core():
    """This process pinned to one core (given back after the test)."""
    before = os.sched_getaffinity(0)
    core = min(before)
    os.sched_setaffinity(0, {core})
    try:
        yield core
    finally:
        os.sched_setaffinity(0, before)


FAST = Path(__file__).resolve().parents[2] / "deploy" / "experts" / "fast.json"
"""The fast expert (issue 34), on CasADi's virtual machine here (compiling takes a minute on a clean machine)."""


BLASFEO_ENV = "LABYRINTH_TEST_BLASFEO"
"""The fast expert's BLASFEO in a child test process (:func:`test_the_avx2_blasfeo_gives_the_same_labels_busy_and_idle`)."""


def _config(name: str) -> ExpertConfig:
    if name == "default":
        return ExpertConfig()
    fast = config.load(ExpertConfig, FAST)
    return dataclasses.replace(fast, nmpc=dataclasses.replace(fast.nmpc, compiled=False,
                                                               blasfeo=os.environ.get(BLASFEO_ENV, fast.nmpc.blasfeo)))


@pytest.mark.slow
@pytest.mark.parametrize("expert_name", ["default", "fast"])
def test_a_busy_core_gives_the_same_labels_as_an_idle_one(test_board, one_core, expert_name):
    states = _visited(test_board, 40)
    base = _config(expert_name)
    probe = _label_all(Expert(test_board, presets.REAL.model, base, dt=presets.REAL.dt), states)
    # A bound on each solve's CPU time: its wall time (which a machine loaded already inflates) or the CPU time of
    # the whole label (which holds more than the solve: with the fast expert several times more), the smaller.
    slowest_ms = max(_solve_cpu_bound(row) for row in probe)
    # above it: a wall-clock limit would now fail solves on the shared core, a CPU-time limit not
    limit_s = 2.2 * slowest_ms * 1e-3
    config = dataclasses.replace(base, nmpc=dataclasses.replace(base.nmpc, time_limit_s=limit_s))
    expert = Expert(test_board, presets.REAL.model, config, dt=presets.REAL.dt)
    if config.nmpc.blasfeo == "haswell":  # the child process of the AVX2 test: its solvers run on that build
        from labeler import kernels

        assert [p.resolve() for p in kernels.mapped()] == [kernels.library_path().resolve()]
    idle = _label_all(expert, states)

    burners = [subprocess.Popen([sys.executable, "-c", BURN.format(seconds=300)], stdout=subprocess.PIPE, text=True)
               for _ in range(3)]
    try:
        for burner in burners:
            os.sched_setaffinity(burner.pid, {one_core})
            assert burner.stdout.readline() == "busy\n"  # its loop has started, on the core from now on
        loaded = _label_all(expert, states)
    finally:
        for burner in burners:
            burner.kill()
            burner.wait()

    assert all(row[1] == "nmpc" for row in idle), [row[2] for row in idle if row[1] != "nmpc"]
    differ = [(i, idle[i][2:5], loaded[i][2:5], round(idle[i][6], 1), round(loaded[i][6], 1))
              for i in range(len(idle)) if loaded[i][:5] != idle[i][:5]]
    # commands and provenance, bit for bit (else: which, and the labels' CPU ms idle and loaded, against the limit)
    assert [row[:5] for row in loaded] == [row[:5] for row in idle], (differ, round(limit_s * 1e3, 1))
    # the load was real: the same solves took longer in wall time (about four times, sharing the core), and some went
    # past the limit in wall time, so a wall-clock limit would have changed their labels
    # (against the loaded run's own CPU time: on a machine loaded already, the "idle" run is slowed too)
    assert sum(row[5] for row in loaded) > 1.4 * sum(_solve_cpu_bound(row) for row in loaded)
    assert any(row[5] > limit_s * 1e3 for row in loaded)


@pytest.mark.slow
def test_the_avx2_blasfeo_gives_the_same_labels_busy_and_idle():
    """The fast expert on BLASFEO's AVX2 build (``fast-haswell.json``), in a child process: this one may have
    loaded CasADi's own build, and a process runs on one."""
    avx2_build_or_skip()
    root = Path(__file__).resolve().parents[2]
    test = f"{Path(__file__).relative_to(root)}::test_a_busy_core_gives_the_same_labels_as_an_idle_one[fast]"
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "slow", test],
                          cwd=root, env=dict(os.environ, **{BLASFEO_ENV: "haswell"}), capture_output=True, text=True,
                          timeout=500)  # under the test's own 600 s
    assert done.returncode == 0 and "1 passed" in done.stdout, done.stdout[-3000:] + done.stderr[-2000:]
