"""Installing BLASFEO's AVX2 build (deploy/kernels.py): only the library out of the pinned wheel, under the soname
CasADi's plugins ask for, and nothing from a wheel that is not the pinned one.

The wheels here are made in the test (a real shared library in the pinned wheel's layout), so no download; the
library is loaded only in a child process (its soname is BLASFEO's: loaded here, it would stand in for BLASFEO).
"""
from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from deploy import kernels as install_kernels
from labeler import kernels


def _wheel_with_a_library(tmp_path: Path) -> Path:
    """A wheel holding a real shared library (soname libblasfeo.so, as acados' is) where the pinned one holds BLASFEO."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("needs a C compiler")
    try:
        install_kernels.patchelf()
    except kernels.KernelError:
        pytest.skip("needs patchelf")
    source = tmp_path / "k.c"
    source.write_text("int kernel_answer(void) { return 42; }\n")
    built = tmp_path / "libblasfeo.so"
    subprocess.run([cc, "-shared", "-fPIC", "-Wl,-soname,libblasfeo.so", "-o", str(built), str(source)], check=True)
    wheel = tmp_path / kernels.WHEEL_FILE
    with zipfile.ZipFile(wheel, "w") as z:
        z.write(built, install_kernels.MEMBER)
    return wheel


def test_install_takes_the_library_out_of_the_wheel_under_the_name_casadi_asks_for(tmp_path):
    wheel = _wheel_with_a_library(tmp_path)
    target = tmp_path / "cache" / kernels.SONAME
    digest = hashlib.sha256(wheel.read_bytes()).hexdigest()
    assert install_kernels.install(wheel, expected_sha256=digest, target=target) == target
    soname = subprocess.run([install_kernels.patchelf(), "--print-soname", str(target)], capture_output=True, text=True,
                            check=True)
    assert soname.stdout.strip() == kernels.SONAME
    load = f"import ctypes; print(ctypes.CDLL({str(target)!r}).kernel_answer())"
    assert subprocess.run([sys.executable, "-c", load], capture_output=True, text=True, check=True).stdout == "42\n"
    # installed again: the same bytes, the file left as it is (a running process may have it loaded)
    before = target.stat().st_ino
    install_kernels.install(wheel, expected_sha256=digest, target=target)
    assert target.stat().st_ino == before
    assert [p.name for p in target.parent.iterdir()] == [kernels.SONAME]  # no staged file left behind


def test_install_refuses_a_wheel_that_is_not_the_pinned_one(tmp_path):
    wheel = _wheel_with_a_library(tmp_path)
    target = tmp_path / "cache" / kernels.SONAME
    with pytest.raises(kernels.KernelError, match="not the pinned"):
        install_kernels.install(wheel, target=target)  # the real pin: this wheel is another
    assert not target.exists()


def test_compile_builds_the_default_expert_and_says_where_its_library_is(capsys):
    """``labyrinth kernels --compile`` (deploy/setup.sh runs it): the default expert's plan functions end in the native
    cache, so a run's first labellers find them there."""
    from actors.sim.config import RigConfig
    from common import teachers
    from common.native import usable_compiler
    from deploy.cli import main
    from labeler import compiled
    from labeler.config import online
    from labeler.expert import settings

    assert main(["kernels", "--compile"]) == 0
    out = capsys.readouterr().out.splitlines()
    rig = RigConfig()
    assert out[2] == f"the default expert runs on: {kernels.resolve('auto')}"
    ready = out[-1]
    assert ready.startswith(f"default expert {teachers.name(teachers.MPC, settings(online(), rig.model, rig.dt))} ready in ")
    if usable_compiler(None) is None:
        assert ready.endswith("CasADi's virtual machine")
    else:
        library = Path(ready.rsplit(": ", 1)[1])
        assert library.exists() and library.parent == compiled.cache_dir()
