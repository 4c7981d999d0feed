"""The plan's functions as compiled C: CasADi code generation, the system C compiler, a disk cache.

The NLP solver evaluates the cost, constraints and their derivatives several
times per iteration; CasADi runs them on its virtual machine unless they are
compiled. :func:`library` writes the C code of every function a solver
evaluates, compiles it into a shared library and keeps it in a cache keyed by
the code itself (so one board and problem compile once per machine; workers
that start together wait for the first to finish rather than compile again).
Where no compiler is found, or compiling fails, it returns None and the
caller keeps the virtual machine, which computes the same numbers more slowly.
"""
from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca

log = logging.getLogger(__name__)

CACHE_ENV = "LABYRINTH_CACHE"
"""Environment variable naming the cache directory (default: ~/.cache/labyrinth-dagger)."""
COMPILER_ENV = "CC"


def cache_dir() -> Path:
    root = os.environ.get(CACHE_ENV) or os.path.join(os.path.expanduser("~"), ".cache", "labyrinth-dagger")
    return Path(root) / "nmpc"


def compiler() -> str | None:
    """The C compiler to use: $CC, else gcc, cc or clang on the PATH; None if there is none."""
    for name in filter(None, (os.environ.get(COMPILER_ENV), "gcc", "cc", "clang")):
        found = shutil.which(name)
        if found:
            return found
    return None


def library(solver: ca.Function, *, flags: tuple[str, ...], cc: str | None = None, directory: Path | None = None) -> Path | None:
    """A shared library of ``solver``'s functions (from the cache or compiled now), or None without a compiler."""
    cc = cc or compiler()
    if cc is None or shutil.which(cc) is None:
        log.warning("nmpc: no C compiler found (set $CC); the plan's functions run on CasADi's virtual machine, "
                    "about a tenth slower")
        return None
    directory = directory or cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        generator = ca.CodeGenerator("nmpc_functions", {"with_header": False})
        generator.add(solver.oracle())  # what Function.generate_dependencies writes, but into our directory
        for name in solver.get_function():
            generator.add(solver.get_function(name))
        source = Path(generator.generate(tmp + os.sep))
        key = hashlib.sha256(source.read_bytes() + " ".join((cc, *flags, ca.__version__)).encode()).hexdigest()[:24]
        target = directory / f"nmpc-{key}.so"
        if target.exists():
            return target
        with _Lock(directory / f"nmpc-{key}.lock"):
            if target.exists():  # another worker compiled it while we waited
                return target
            t0 = time.perf_counter()
            log.info("nmpc: compiling the plan's functions (%d kB of C, %s %s); once per problem and machine",
                     source.stat().st_size // 1024, Path(cc).name, " ".join(flags))
            built = Path(tmp) / "nmpc.so"
            done = subprocess.run([cc, *flags, "-fPIC", "-shared", str(source), "-o", str(built), "-lm"],
                                  capture_output=True, text=True)
            if done.returncode != 0:
                log.warning("nmpc: compiling failed (%s); the plan's functions run on CasADi's virtual machine",
                            done.stderr.strip()[-500:])
                return None
            os.replace(built, target)
            log.info("nmpc: compiled in %.0f s into %s", time.perf_counter() - t0, target)
    return target


class _Lock:
    """An exclusive file lock (POSIX), held while one process compiles."""

    def __init__(self, path: Path):
        self.path = path
        self._file = None

    def __enter__(self) -> "_Lock":
        import fcntl

        self._file = open(self.path, "a+")
        fcntl.flock(self._file.fileno(), fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc) -> None:
        self._file.close()
