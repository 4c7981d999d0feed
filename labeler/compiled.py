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

import logging
import os
import tempfile
from pathlib import Path

import casadi as ca

from common.native import CACHE_ENV, cache_root, compiler, shared_library, usable_compiler

log = logging.getLogger(__name__)

__all__ = ["CACHE_ENV", "cache_dir", "compiler", "library"]


def cache_dir() -> Path:
    return cache_root() / "nmpc"


def library(solver: ca.Function, *, flags: tuple[str, ...], cc: str | None = None, directory: Path | None = None) -> Path | None:
    """A shared library of ``solver``'s functions (from the cache or compiled now), or None without a compiler."""
    fallback = "the plan's functions run on CasADi's virtual machine, about a tenth slower"
    cc = usable_compiler(cc)
    if cc is None:  # before generating the code
        log.warning("nmpc: no C compiler found (set $CC); %s", fallback)
        return None
    directory = directory or cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        generator = ca.CodeGenerator("nmpc_functions", {"with_header": False})
        generator.add(solver.oracle())  # what Function.generate_dependencies writes, but into our directory
        for name in solver.get_function():
            generator.add(solver.get_function(name))
        source = Path(generator.generate(tmp + os.sep)).read_text()
    return shared_library(source, stem="nmpc", flags=flags, directory=directory, extra_key=ca.__version__, cc=cc,
                          fallback=fallback, logger=log)
