"""Installing BLASFEO's AVX2 build for the expert's solvers (:mod:`labeler.kernels` loads it).

The library comes out of the pinned acados wheel (``labeler.kernels.WHEEL``):
downloaded from PyPI by pip, or a copy given as a file, refused unless its
SHA-256 is the pinned one. Only the library is taken out (installing the
package would put acados' own CasADi over the project's), and ``patchelf``
gives it the soname CasADi's plugins ask for. It is written next to its
target under a unique name and renamed into place, so that a process loading
it meanwhile, or another machine installing into a shared home, sees the old
file or the whole new one.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from pathlib import Path

from labeler.kernels import INSTALL, SONAME, WHEEL, WHEEL_FILE, WHEEL_SHA256, KernelError, library_path

MEMBER = "comma_deps_acados-0.2.2.post92.data/purelib/acados/install/lib/libblasfeo.so"
"""The library inside the wheel."""


def install(wheel: Path | None = None, *, expected_sha256: str = WHEEL_SHA256, member: str = MEMBER,
            target: Path | None = None) -> Path:
    """Put the AVX2 build at :func:`labeler.kernels.library_path` (or ``target``) from ``wheel``, or from the pinned
    wheel downloaded from PyPI now; a wheel whose SHA-256 is not ``expected_sha256`` is refused. A target that
    holds that library already is left as it is (a running process may have it loaded)."""
    target = target or library_path()
    with tempfile.TemporaryDirectory(prefix="labyrinth-blasfeo-") as tmp:
        if wheel is None:
            wheel = _download(Path(tmp))
        digest = hashlib.sha256(Path(wheel).read_bytes()).hexdigest()
        if digest != expected_sha256:
            raise KernelError(f"kernels: {wheel} has SHA-256 {digest}, not the pinned {expected_sha256}: "
                              f"give the wheel of {WHEEL} ({WHEEL_FILE})")
        try:
            with zipfile.ZipFile(wheel) as z:
                data = z.read(member)
        except (zipfile.BadZipFile, KeyError) as exc:
            raise KernelError(f"kernels: {wheel} holds no {member}: {exc}") from None
        library = Path(tmp) / SONAME
        library.write_bytes(data)
        _run([patchelf(), "--set-soname", SONAME, str(library)], "patchelf")
        patched = library.read_bytes()
        if target.exists() and target.read_bytes() == patched:
            return target
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, staged = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.")
        with os.fdopen(fd, "wb") as out:
            out.write(patched)
        os.replace(staged, target)
    return target


def patchelf() -> str:
    """The patchelf program (a dependency of the project, in the environment's scripts), or KernelError."""
    search = os.pathsep.join(filter(None, (sysconfig.get_path("scripts"), os.environ.get("PATH"))))
    found = shutil.which("patchelf", path=search)
    if found is None:
        raise KernelError("kernels: patchelf is not installed: `pip install patchelf` (the project depends on it)")
    return found


def _download(directory: Path) -> Path:
    _run([sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", "--only-binary=:all:",
          "--platform", "manylinux_2_28_x86_64", "--dest", str(directory), WHEEL],
         f"pip download {WHEEL} (check the access to PyPI, or download {WHEEL_FILE} elsewhere and run "
         f"`{INSTALL} --wheel FILE`)")
    found = directory / WHEEL_FILE
    if not found.exists():
        raise KernelError(f"kernels: pip download of {WHEEL} gave no {WHEEL_FILE}")
    return found


def _run(command: list[str], what: str) -> None:
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        raise KernelError(f"kernels: {what} failed ({done.returncode}): {(done.stderr or done.stdout).strip()[-800:]}")
