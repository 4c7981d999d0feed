"""The BLASFEO under the expert's solvers (labeler/kernels.py): the AVX2 build loaded in place of CasADi's own,
one per process, refused with a way out where it cannot be had.

The loading tests run in child processes: CasADi binds hpipm and fatrop to the first BLASFEO a process loads,
and this test process may have loaded CasADi's own already.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import casadi
import pytest

from actors.sim.config import RigConfig
from common import config, teachers
from common.dynamics import PlateModel
from labeler import kernels
from labeler.config import BLASFEO_BUILDS, ExpertConfig, NmpcConfig
from labeler.expert import settings

ROOT = Path(__file__).resolve().parents[2]
REQUIRE_ENV = "LABYRINTH_REQUIRE_AVX2_BLASFEO"
"""Set by .ci/run: where the CPU runs the AVX2 build, its tests fail rather than skip when it is missing."""

CHILD = r"""
import json, sys
import numpy as np
from common import layout as layouts
from common.roles import StepContext
from labeler import kernels
from labeler.config import ExpertConfig, NmpcConfig
from labeler.expert import Expert
board = layouts.load("test")
def expert(blasfeo):
    nmpc = NmpcConfig(horizon=20, coarse=((4, 2), (4, 5)), obstacle_stride=1, obstacles_along_reference=True,
                      n_holes=3, n_walls_h=3, n_walls_v=3, warm_solver="sqp", sqp_step_tol=1e-2, blasfeo=blasfeo)
    return Expert(board, config=ExpertConfig(nmpc=nmpc), dt=1 / 55)
e = expert(sys.argv[1])
a, b = board.waypoints[2], board.waypoints[3]
commands = []
for step in range(12):
    s = np.concatenate([a + (0.2 + 0.03 * step) * (b - a), 0.03 * (b - a) / np.linalg.norm(b - a), [0.001, -0.002]])
    label = e.label(s, StepContext(step, 2, 5))
    commands.append([float(v) for v in label.commands] if label.ok else None)
other = "casadi" if sys.argv[1] == "haswell" else "haswell"
try:
    expert(other)
    refused = None
except kernels.KernelError as exc:
    refused = str(exc)
print(json.dumps({"mapped": [str(p) for p in kernels.mapped()], "running": kernels.running(), "commands": commands,
                  "refused": refused}))
"""


def _child(blasfeo: str) -> dict:
    done = subprocess.run([sys.executable, "-c", CHILD, blasfeo], cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def avx2_build_or_skip() -> None:
    """Skip where the AVX2 build cannot run here; fail where it could but is missing and .ci/run asks for it."""
    if not kernels.cpu_supports():
        pytest.skip("this CPU does not run BLASFEO's AVX2 build")
    if casadi.__version__ not in kernels.CASADI_CHECKED:
        pytest.skip(f"BLASFEO's AVX2 build is not checked against CasADi {casadi.__version__}")
    if not kernels.library_path().exists():
        if os.environ.get(REQUIRE_ENV):
            pytest.fail(f"{kernels.library_path()} is missing after deploy/setup.sh")
        pytest.skip(f"BLASFEO's AVX2 build is not installed (`{kernels.INSTALL}`)")


def test_the_avx2_build_replaces_casadis_own_and_labels_as_it_does():
    avx2_build_or_skip()
    ours, theirs = _child("haswell"), _child("casadi")
    # the only BLASFEO in the process: hpipm and fatrop use it
    assert [Path(p).resolve() for p in ours["mapped"]] == [kernels.library_path().resolve()]
    assert len(theirs["mapped"]) == 1 and "casadi" in theirs["mapped"][0]
    assert (ours["running"], theirs["running"]) == ("haswell", "casadi")
    assert all(c is not None for c in ours["commands"]) and all(c is not None for c in theirs["commands"])
    worst = max(abs(x - y) for a, b in zip(ours["commands"], theirs["commands"]) for x, y in zip(a, b))
    assert worst < 1e-4  # rounding apart, the same plans
    # one BLASFEO per process, whichever came first
    assert "one BLASFEO per process" in ours["refused"] and "one BLASFEO per process" in theirs["refused"]


def test_the_setting_is_part_of_the_teachers_name():
    names = {teachers.name(teachers.MPC, settings(ExpertConfig(nmpc=NmpcConfig(blasfeo=b)), PlateModel(), 1 / 55))
             for b in BLASFEO_BUILDS}
    assert len(names) == 2


AUTO_CHILD = r"""
import json, sys
from actors.sim.config import RigConfig
from common import layout as layouts
from labeler import kernels
from labeler.config import ExpertConfig, online
from labeler.expert import Expert
rig = RigConfig()
board = layouts.load("brio")
if sys.argv[1] == "reference-first":
    Expert(board, rig.model, ExpertConfig(), dt=rig.dt)  # the reference, on the casadi wheel's BLASFEO
e = Expert(board, rig.model, online(), dt=rig.dt)
print(json.dumps({"teacher": e.teacher, "blasfeo": e.config.nmpc.blasfeo, "running": kernels.running()}))
"""


def _auto_child(first: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k != kernels.AUTO_ENV}  # unpinned, as on a user's machine
    done = subprocess.run([sys.executable, "-c", AUTO_CHILD, first], cwd=ROOT, capture_output=True, text=True,
                          timeout=300, env=dict(env, PYTHONPATH=str(ROOT)))
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def _file_teacher(name: str) -> str:
    rig = RigConfig()
    expert = config.merge(ExpertConfig(), config.read_json(ROOT / "deploy" / "experts" / name, what="expert"), name)
    return teachers.name(teachers.MPC, settings(expert, rig.model, rig.dt))


def test_the_default_expert_runs_on_the_avx2_build_where_the_host_has_it_and_names_it():
    avx2_build_or_skip()
    child = _auto_child("alone")
    assert (child["blasfeo"], child["running"]) == ("haswell", "haswell")
    assert child["teacher"] == _file_teacher("fast-haswell.json") == "mpc@5e731a1be6"


def test_the_default_expert_takes_the_build_a_process_runs_already_instead_of_refusing():
    child = _auto_child("reference-first")
    assert (child["blasfeo"], child["running"]) == ("casadi", "casadi")
    assert child["teacher"] == _file_teacher("fast.json") == "mpc@b22e1b3a0b"


def test_auto_resolves_to_the_pinned_build_or_to_what_the_process_can_have(monkeypatch):
    for build in BLASFEO_BUILDS:
        assert kernels.resolve(build) == build
        monkeypatch.setenv(kernels.AUTO_ENV, build)
        assert kernels.resolve("auto") == build
    monkeypatch.setenv(kernels.AUTO_ENV, "avx512")
    with pytest.raises(kernels.KernelError, match=kernels.AUTO_ENV):
        kernels.resolve("auto")
    monkeypatch.delenv(kernels.AUTO_ENV)
    monkeypatch.setattr(kernels, "available", lambda: None)
    assert kernels.resolve("auto") == "haswell"
    monkeypatch.setattr(kernels, "available", lambda: "not installed")
    assert kernels.resolve("auto") == "casadi"


def test_a_teachers_name_never_says_auto(monkeypatch):
    rig = RigConfig()
    monkeypatch.setenv(kernels.AUTO_ENV, "haswell")
    auto = ExpertConfig(nmpc=NmpcConfig(blasfeo="auto"))
    assert settings(auto, rig.model, rig.dt)["expert"]["nmpc"]["blasfeo"] == "haswell"
    assert teachers.name(teachers.MPC, settings(auto, rig.model, rig.dt)) == teachers.name(
        teachers.MPC, settings(ExpertConfig(nmpc=NmpcConfig(blasfeo="haswell")), rig.model, rig.dt))


def test_the_default_build_leaves_the_teachers_names_as_they_were():
    rig = RigConfig()  # the default online expert's name before the setting came (seventh sitting, aeb845d)
    assert teachers.name(teachers.MPC, settings(ExpertConfig(), rig.model, rig.dt)) == "mpc@deb8a0e774"


def test_an_unknown_choice_is_refused_with_the_choices():
    with pytest.raises(kernels.KernelError, match="choose one of"):
        kernels.use("openblas")


def test_an_expert_file_naming_an_unknown_build_is_refused_when_read(tmp_path):
    path = tmp_path / "expert.json"
    path.write_text(json.dumps({"nmpc": {"blasfeo": "mkl"}}))
    with pytest.raises(config.ConfigError, match="choose one of"):
        config.load(ExpertConfig, path)


@pytest.mark.parametrize("cpu, version, installed, fix", [
    (False, "3.8.2", True, "needs an x86-64 CPU with AVX2"),
    (True, "3.9.0", True, "pip install casadi=="),
    (True, "3.8.2", False, "labyrinth kernels --install"),
])
def test_a_build_that_cannot_be_had_is_refused_with_the_way_out(monkeypatch, tmp_path, cpu, version, installed, fix):
    monkeypatch.setenv("LABYRINTH_CACHE", str(tmp_path))
    if installed:
        kernels.library_path().parent.mkdir(parents=True)
        kernels.library_path().write_bytes(b"")
    monkeypatch.setattr(kernels, "_loaded", None)
    monkeypatch.setattr(kernels, "mapped", lambda: [])
    monkeypatch.setattr(kernels, "cpu_supports", lambda: cpu)
    monkeypatch.setattr(casadi, "__version__", version)
    with pytest.raises(kernels.KernelError, match=fix):
        kernels.use("haswell")


def test_a_build_that_does_not_load_says_to_install_it_again(monkeypatch, tmp_path):
    monkeypatch.setenv("LABYRINTH_CACHE", str(tmp_path))
    kernels.library_path().parent.mkdir(parents=True)
    kernels.library_path().write_bytes(b"not a library")
    monkeypatch.setattr(kernels, "_loaded", None)
    monkeypatch.setattr(kernels, "mapped", lambda: [])
    monkeypatch.setattr(kernels, "cpu_supports", lambda: True)
    monkeypatch.setattr(casadi, "__version__", kernels.CASADI_CHECKED[0])
    with pytest.raises(kernels.KernelError, match="does not load.*--install` again"):
        kernels.use("haswell")


def test_the_other_build_loaded_first_is_refused(monkeypatch):
    monkeypatch.setattr(kernels, "_loaded", None)
    monkeypatch.setattr(kernels, "mapped", lambda: [Path("/venv/site-packages/casadi/libblasfeo.so.0")])
    with pytest.raises(kernels.KernelError, match="one BLASFEO per process.*once per setting"):
        kernels.use("haswell")
    kernels.use("casadi")  # the same build again: nothing to do
    monkeypatch.setattr(kernels, "_loaded", Path("/cache/libblasfeo.so.0"))
    with pytest.raises(kernels.KernelError, match="one BLASFEO per process"):
        kernels.use("casadi")
    kernels.use("haswell")  # loaded already: nothing to do


def test_the_maps_name_blasfeo_by_the_path_it_was_loaded_from():
    maps = [
        "7f00-7f10 r-xp 00000000 08:01 123 /usr/lib/libc.so.6\n",
        "7f10-7f20 r-xp 00000000 08:01 456 /home/a user/.cache/blasfeo/libblasfeo.so.0 (deleted)\n",
        "7f20-7f30 r--p 00010000 08:01 456 /home/a user/.cache/blasfeo/libblasfeo.so.0 (deleted)\n",
        "7f30-7f40 rw-p 00000000 00:00 0\n",
    ]
    assert kernels.blasfeo_paths(maps) == [Path("/home/a user/.cache/blasfeo/libblasfeo.so.0")]


@pytest.mark.parametrize("maps, loaded, build", [
    ([], None, None),
    (["/venv/site-packages/casadi/libblasfeo.so.0"], None, "casadi"),
    (["/cache/libblasfeo.so.0"], "/cache/libblasfeo.so.0", "haswell"),
    (["/cache/libblasfeo.so.0", "/venv/site-packages/casadi/libblasfeo.so.0"], "/cache/libblasfeo.so.0", "mixed"),
])
def test_the_build_running_is_read_from_the_libraries_loaded(monkeypatch, maps, loaded, build):
    monkeypatch.setattr(kernels, "mapped", lambda: [Path(p) for p in maps])
    monkeypatch.setattr(kernels, "_loaded", Path(loaded) if loaded else None)
    assert kernels.running() == build
