"""C sources compiled by the system's C compiler into shared libraries, cached on disk.

The expert's plan functions (``labeler/compiled.py``) and the actor's network
kernel (``actors/native_policy.py``) are compiled once per source, compiler,
flags and machine, and loaded from the cache afterwards; processes that start
together wait for the first to finish rather than compile again. Where no
compiler is found, or compiling fails, :func:`shared_library` returns None and
the caller keeps its pure-Python path, which computes the same numbers more
slowly.
"""
from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

log = logging.getLogger(__name__)

CACHE_ENV = "LABYRINTH_CACHE"
"""Environment variable naming the cache directory (default: ~/.cache/labyrinth-dagger)."""
COMPILER_ENV = "CC"


def cache_root() -> Path:
    return Path(os.environ.get(CACHE_ENV) or os.path.join(os.path.expanduser("~"), ".cache", "labyrinth-dagger"))


def compiler() -> str | None:
    """The C compiler to use: $CC, else gcc, cc or clang on the PATH; None if there is none."""
    for name in filter(None, (os.environ.get(COMPILER_ENV), "gcc", "cc", "clang")):
        found = shutil.which(name)
        if found:
            return found
    return None


def usable_compiler(cc: str | None = None) -> str | None:
    """``cc`` (or :func:`compiler`) where it can be run, else None."""
    cc = cc or compiler()
    return cc if cc is not None and shutil.which(cc) is not None else None


def machine_key() -> str:
    """What a library built with ``-march=native`` depends on: the CPU's model and instruction set (a cache
    shared between different machines must not hand one's library to the other)."""
    fields = ("model name", "flags", "Features", "CPU implementer", "CPU part")  # x86, then ARM
    try:
        with open("/proc/cpuinfo") as f:
            lines = sorted({line for line in f if line.startswith(fields)})
    except OSError:
        lines = [platform.processor()]
    return platform.machine() + "".join(lines)


def shared_library(source: str, *, stem: str, flags: tuple[str, ...], directory: Path, extra_key: str = "",
                   cc: str | None = None, fallback: str = "keeping the slower path",
                   logger: logging.Logger = log) -> Path | None:
    """The shared library of C ``source`` (from ``directory`` or compiled now), or None without a compiler or
    when compiling fails; ``fallback`` says in the warning what the caller does then."""
    cc = usable_compiler(cc)
    if cc is None:
        logger.warning("%s: no C compiler found (set $CC); %s", stem, fallback)
        return None
    directory.mkdir(parents=True, exist_ok=True)
    if any("native" in flag for flag in flags):  # the code is this CPU's own
        extra_key += machine_key()
    key = hashlib.sha256((source + " ".join((cc, *flags, extra_key))).encode()).hexdigest()[:24]
    target = directory / f"{stem}-{key}.so"
    if target.exists():
        return target
    with FileLock(directory / f"{stem}-{key}.lock"), tempfile.TemporaryDirectory(dir=directory) as tmp:
        if target.exists():  # another process compiled it while we waited
            return target
        t0 = time.perf_counter()
        logger.info("%s: compiling %d kB of C (%s %s); once per source and machine", stem, len(source) // 1024,
                    Path(cc).name, " ".join(flags))
        path = Path(tmp) / f"{stem}.c"
        path.write_text(source)
        built = Path(tmp) / f"{stem}.so"
        done = subprocess.run([cc, *flags, "-fPIC", "-shared", str(path), "-o", str(built), "-lm"],
                              capture_output=True, text=True)
        if done.returncode != 0:
            logger.warning("%s: compiling failed (%s); %s", stem, done.stderr.strip()[-500:], fallback)
            return None
        os.replace(built, target)
        logger.info("%s: compiled in %.1f s into %s", stem, time.perf_counter() - t0, target)
    return target


def c_function(source: str, symbol: str, *, stem: str, flags: tuple[str, ...], argtypes: list, restype,
               fallback: str, extra_key: str = "", logger: logging.Logger = log):
    """``symbol`` of C ``source``, compiled once into ``cache_root() / stem`` and loaded through ctypes with its
    argument and result types set; None, after a warning that says ``fallback`` (what the caller does then),
    without a compiler, when compiling fails, where the cache cannot be written or its library does not load."""
    try:
        path = shared_library(source, stem=stem, flags=flags, directory=cache_root() / stem, extra_key=extra_key,
                              fallback=fallback, logger=logger)
    except OSError as exc:  # no writable cache
        logger.warning("%s: cannot compile (%s); %s (set %s to a writable folder)", stem, exc, fallback, CACHE_ENV)
        return None
    if path is None:
        return None
    try:
        fn = getattr(ctypes.CDLL(str(path)), symbol)
    except (OSError, AttributeError) as exc:  # a damaged library in the cache: delete it to compile again
        logger.warning("%s: cannot load %s (%s); %s (delete the file to compile again)", stem, path, exc, fallback)
        return None
    fn.argtypes, fn.restype = argtypes, restype
    return fn


class FileLock:
    """An exclusive file lock (POSIX), held while one process compiles."""

    def __init__(self, path: Path):
        self.path = path
        self._file = None

    def __enter__(self) -> "FileLock":
        import fcntl

        self._file = open(self.path, "a+")
        fcntl.flock(self._file.fileno(), fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc) -> None:
        self._file.close()
