"""The BLASFEO under the expert's solvers (labeler/kernels.py): the AVX2 build loaded in place of CasADi's own,
one per process, refused with a way out where it cannot be had, installed from a pinned wheel only.

The loading tests run in child processes: CasADi binds hpipm and fatrop to the first BLASFEO a process loads,
and this test process has loaded CasADi's own already.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from common import teachers
from common.dynamics import PlateModel
from labeler import kernels
from labeler.config import ExpertConfig, NmpcConfig
from labeler.expert import settings

ROOT = Path(__file__).resolve().parents[2]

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
print(json.dumps({"mapped": [str(p) for p in kernels.mapped()], "commands": commands, "refused": refused}))
"""


def _child(blasfeo: str) -> dict:
    done = subprocess.run([sys.executable, "-c", CHILD, blasfeo], cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def _avx2_build_or_skip() -> None:
    if not kernels.cpu_supports():
        pytest.skip("this CPU does not run BLASFEO's AVX2 build")
    if not kernels.library_path().exists():
        if os.environ.get("CI"):  # deploy/setup.sh installs it where the CPU runs it: missing is a broken setup
            pytest.fail(f"{kernels.library_path()} is missing after deploy/setup.sh")
        pytest.skip(f"BLASFEO's AVX2 build is not installed (`{kernels.INSTALL}`)")


def test_the_avx2_build_replaces_casadis_own_and_labels_as_it_does():
    _avx2_build_or_skip()
    ours, theirs = _child("haswell"), _child("casadi")
    assert ours["mapped"] == [str(kernels.library_path().resolve())]  # the only BLASFEO in the process: hpipm and fatrop use it
    assert len(theirs["mapped"]) == 1 and "casadi" in theirs["mapped"][0]
    assert all(c is not None for c in ours["commands"]) and all(c is not None for c in theirs["commands"])
    worst = max(abs(x - y) for a, b in zip(ours["commands"], theirs["commands"]) for x, y in zip(a, b))
    assert worst < 1e-4  # rounding apart, the same plans
    # one BLASFEO per process, whichever came first
    assert "one BLASFEO per process" in ours["refused"] and "one BLASFEO per process" in theirs["refused"]


def test_the_setting_is_part_of_the_teachers_name():
    names = {teachers.name(teachers.MPC, settings(ExpertConfig(nmpc=NmpcConfig(blasfeo=b)), PlateModel(), 1 / 55))
             for b in kernels.CHOICES}
    assert len(names) == 2


def test_an_unknown_choice_is_refused_with_the_choices():
    with pytest.raises(kernels.KernelError, match="choose one of"):
        kernels.use("openblas")


@pytest.mark.parametrize("cpu, installed, fix", [(False, True, "use blasfeo 'casadi'"),
                                                  (True, False, "labyrinth kernels --install")])
def test_a_build_that_cannot_be_had_is_refused_with_the_way_out(monkeypatch, tmp_path, cpu, installed, fix):
    monkeypatch.setenv("LABYRINTH_CACHE", str(tmp_path))
    if installed:
        kernels.library_path().parent.mkdir(parents=True)
        kernels.library_path().write_bytes(b"")
    monkeypatch.setattr(kernels, "mapped", lambda: [])
    monkeypatch.setattr(kernels, "cpu_supports", lambda: cpu)
    with pytest.raises(kernels.KernelError, match=fix):
        kernels.use("haswell")


def test_the_other_build_loaded_first_is_refused(monkeypatch, tmp_path):
    monkeypatch.setenv("LABYRINTH_CACHE", str(tmp_path))
    monkeypatch.setattr(kernels, "mapped", lambda: [Path("/venv/site-packages/casadi/libblasfeo.so.0")])
    with pytest.raises(kernels.KernelError, match="one BLASFEO per process"):
        kernels.use("haswell")
    kernels.use("casadi")  # the same build again: nothing to do
    monkeypatch.setattr(kernels, "mapped", lambda: [kernels.library_path().resolve()])
    with pytest.raises(kernels.KernelError, match="one BLASFEO per process"):
        kernels.use("casadi")


def _wheel_with_a_library(tmp_path: Path) -> Path:
    """A wheel holding a real shared library (soname libblasfeo.so, as acados' is) where the pinned one holds BLASFEO."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None or shutil.which("patchelf", path=os.pathsep.join([str(Path(sys.executable).parent), os.environ["PATH"]])) is None:
        pytest.skip("needs a C compiler and patchelf")
    source = tmp_path / "k.c"
    source.write_text("int kernel_answer(void) { return 42; }\n")
    built = tmp_path / "libblasfeo.so"
    subprocess.run([cc, "-shared", "-fPIC", "-Wl,-soname,libblasfeo.so", "-o", str(built), str(source)], check=True)
    wheel = tmp_path / kernels.WHEEL_FILE
    with zipfile.ZipFile(wheel, "w") as z:
        z.write(built, kernels.MEMBER)
    return wheel


def test_install_takes_the_library_out_of_the_wheel_under_the_name_casadi_asks_for(tmp_path):
    wheel = _wheel_with_a_library(tmp_path)
    target = tmp_path / "cache" / kernels.SONAME
    digest = hashlib.sha256(wheel.read_bytes()).hexdigest()
    assert kernels.install(wheel, expected_sha256=digest, target=target) == target
    soname = subprocess.run([kernels._patchelf(), "--print-soname", str(target)], capture_output=True, text=True, check=True)
    assert soname.stdout.strip() == kernels.SONAME
    import ctypes

    assert ctypes.CDLL(str(target)).kernel_answer() == 42  # the library itself, loadable


def test_install_refuses_a_wheel_that_is_not_the_pinned_one(tmp_path):
    wheel = _wheel_with_a_library(tmp_path)
    target = tmp_path / "cache" / kernels.SONAME
    with pytest.raises(kernels.KernelError, match="not the pinned"):
        kernels.install(wheel, target=target)  # the real pin: this wheel is another
    assert not target.exists()


def test_an_expert_file_naming_an_unknown_build_is_refused_when_read(tmp_path):
    from common import config

    path = tmp_path / "expert.json"
    path.write_text(json.dumps({"nmpc": {"blasfeo": "mkl"}}))
    with pytest.raises(config.ConfigError, match="choose one of"):
        config.load(ExpertConfig, path)


def test_the_default_build_leaves_the_teachers_names_as_they_were():
    from actors.sim.config import RigConfig

    rig = RigConfig()  # the default online expert's name before the setting came (seventh sitting, aeb845d)
    assert teachers.name(teachers.MPC, settings(ExpertConfig(), rig.model, rig.dt)) == "mpc@deb8a0e774"
