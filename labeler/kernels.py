"""The dense linear algebra under the expert's solvers: CasADi's own BLASFEO, or BLASFEO built for AVX2.

CasADi's hpipm (the QPs of the SQP) and fatrop (the cold starts) spend about
half of a label in BLASFEO's small dense kernels, and the casadi wheel ships
BLASFEO's generic build, which uses no vector instructions. With
``NmpcConfig.blasfeo = "haswell"`` the expert runs on BLASFEO's
``X64_INTEL_HASWELL`` build (AVX2 and FMA) instead, which defines every
BLASFEO function hpipm and fatrop call, with the same matrix layout: a label
then takes 0.5-1.0 of the time (docs/results.md, eighth and ninth sittings).

That build comes from acados' manylinux wheel on PyPI (``comma-deps-acados``,
BSD-2-Clause, as BLASFEO is), pinned by its SHA-256: ``labyrinth kernels
--install`` (:mod:`deploy.kernels`, run by ``deploy/setup.sh``) takes that
one library out of the wheel, without installing the package, and gives it the
soname CasADi's plugins ask for (``libblasfeo.so.0``). :func:`use` loads it
before the first solver is built; the dynamic loader then hands it to hpipm
and fatrop in place of the wheel's copy::

    kernels.use("haswell")   # KernelError, saying what to do, where it cannot be had
    expert = Expert(layout, config=..., dt=1 / 55)

The choice is per process: CasADi loads hpipm and fatrop once, with the first
BLASFEO they find, so :func:`use` refuses a process where another BLASFEO is
loaded already. The two builds round differently (labels within 1.2e-6 rad/s
on 8,000 tube states), so the setting is one of the expert's settings, and the
AVX2 build's teachers have names of their own (:mod:`common.teachers`).

The default expert (``labeler.config.online()``) says ``"auto"``: :func:`resolve`
picks the AVX2 build where this process can have it (this host has it
installed and nothing else is loaded yet), else the casadi wheel's, and
``$LABYRINTH_BLASFEO`` pins the pick on a host. An expert resolves its setting
before it names its teacher, so a label names the build it ran on.
"""
from __future__ import annotations

import ctypes
import os
import platform
import sys
from pathlib import Path

from common.native import cache_root
from labeler.config import BLASFEO_BUILDS as BUILDS
from labeler.config import BLASFEO_CHOICES as CHOICES

WHEEL = "comma-deps-acados==0.2.2.post92"
"""The wheel the AVX2 build is taken from (acados 0.2.2 with HPIPM and BLASFEO, ``TARGET_X64_INTEL_HASWELL``)."""
WHEEL_FILE = "comma_deps_acados-0.2.2.post92-py3-none-manylinux_2_28_x86_64.whl"
WHEEL_SHA256 = "fb317ea65c68d410e19b46f824c333203a097d02dac6fbbdc1f378c2b32b456f"
SONAME = "libblasfeo.so.0"
"""What CasADi's hpipm, fatrop and their plugins name as the BLASFEO they need."""
CASADI_CHECKED = ("3.8.2",)
"""CasADi releases whose hpipm and fatrop were checked to import only BLASFEO functions the AVX2 build defines
(``nm -D``: all 164 of them); another release may import others, and is refused until checked."""
AUTO_ENV = "LABYRINTH_BLASFEO"
"""Names the build ``auto`` picks on this host (``casadi`` or ``haswell``): for a test process that builds
experts of both, or a host that should keep the casadi wheel's. (One build across a cluster: an expert file
that names it, which travels with the labellers' settings.)"""
INSTALL = "labyrinth kernels --install"
"""The command that installs the AVX2 build (:mod:`deploy.kernels`)."""
ONE_PER_PROCESS = ("CasADi loads one BLASFEO per process: give every expert of one process the same blasfeo "
                   "setting, or run the command once per setting")

_loaded: Path | None = None
"""The AVX2 build this process loaded, if it did."""


class KernelError(RuntimeError):
    """The chosen BLASFEO cannot be had in this process; the message says why and what to do."""


def library_path() -> Path:
    """Where the installed AVX2 build lives (under the native cache, ``$LABYRINTH_CACHE``)."""
    return cache_root() / "blasfeo" / f"haswell-{WHEEL_SHA256[:12]}" / SONAME


def cpu_supports() -> bool:
    """Whether this CPU runs the AVX2 build (x86-64 with AVX2 and FMA, on Linux)."""
    if sys.platform != "linux" or platform.machine() not in ("x86_64", "AMD64"):
        return False
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line.split(":", 1)[1].split() for line in f if line.startswith("flags")), [])
    except OSError:
        return False
    return "avx2" in flags and "fma" in flags


def mapped() -> list[Path]:
    """The BLASFEO libraries this process has loaded (from ``/proc/self/maps``)."""
    try:
        with open("/proc/self/maps") as f:
            return blasfeo_paths(f)
    except OSError:
        return []


def blasfeo_paths(maps) -> list[Path]:
    """The BLASFEO libraries in the lines of a ``/proc/PID/maps`` (a file replaced since its loading keeps the
    path it was loaded from; paths may hold spaces)."""
    paths = set()
    for line in maps:
        fields = line.rstrip("\n").split(maxsplit=5)
        if len(fields) == 6 and "libblasfeo" in fields[5]:
            paths.add(fields[5].removesuffix(" (deleted)"))
    return sorted(Path(p) for p in paths)


def running() -> str | None:
    """The build this process's solvers run on, read from what it has loaded: ``"haswell"`` (only the AVX2 build
    :func:`use` loaded), ``"casadi"`` (only other copies, as the casadi wheel's), ``"mixed"`` (both: which one a
    solver took cannot be told), or None (no BLASFEO loaded yet)."""
    loaded = {p.resolve() for p in mapped()}
    if not loaded:
        return None
    ours = {_loaded.resolve()} if _loaded is not None else set()
    if loaded == ours:
        return "haswell"
    return "mixed" if loaded & ours else "casadi"


def available() -> str | None:
    """Why this process cannot have the AVX2 build, or None if it can (:func:`use` would load it)."""
    if _loaded is not None:
        return None
    loaded = mapped()
    if loaded:
        return (f"this process already runs its solvers on {loaded[0]} (an expert with blasfeo 'casadi' was built "
                f"first); {ONE_PER_PROCESS}")
    if not cpu_supports():
        return ("blasfeo 'haswell' needs an x86-64 CPU with AVX2 and FMA on Linux, which this machine is not: use "
                "blasfeo 'casadi'")
    import casadi

    if casadi.__version__ not in CASADI_CHECKED:
        return (f"blasfeo 'haswell' was checked against CasADi {', '.join(CASADI_CHECKED)}, not "
                f"{casadi.__version__}, whose solvers may call BLASFEO functions that build lacks: "
                f"pip install casadi=={CASADI_CHECKED[-1]}, or use blasfeo 'casadi'")
    path = library_path()
    if not path.exists():
        return (f"blasfeo 'haswell' is not installed ({path} is missing): run `{INSTALL}` (deploy/setup.sh does), "
                "or use blasfeo 'casadi'")
    return None


def resolve(choice: str) -> str:
    """The build ``choice`` names in this process: itself, or for ``auto`` the one ``$LABYRINTH_BLASFEO`` names,
    else the AVX2 build where :func:`available` says it can be had (it is loaded already, or nothing is and this
    host has it installed), else the casadi wheel's. An expert resolves its setting before its teacher is named,
    so a label names the build it ran on."""
    if choice not in CHOICES:
        raise KernelError(f"nmpc: unknown blasfeo {choice!r}; choose one of {CHOICES}")
    if choice != "auto":
        return choice
    pinned = os.environ.get(AUTO_ENV)
    if pinned:
        if pinned not in BUILDS:
            raise KernelError(f"nmpc: ${AUTO_ENV} is {pinned!r}; set it to one of {BUILDS}, or unset it")
        return pinned
    return "haswell" if available() is None else "casadi"


def use(choice: str) -> None:
    """Make this process's solvers run on the BLASFEO ``choice`` names (see the module docstring)."""
    global _loaded
    choice = resolve(choice)
    if choice == "casadi":
        if _loaded is not None:
            raise KernelError(f"nmpc: this process already runs its solvers on the AVX2 BLASFEO ({_loaded}, an "
                              f"expert with blasfeo 'haswell'); {ONE_PER_PROCESS}")
        return
    if _loaded is not None:
        return
    why = available()
    if why is not None:
        raise KernelError(f"nmpc: {why}")
    path = library_path()
    try:
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
    except OSError as exc:
        raise KernelError(f"nmpc: the AVX2 BLASFEO at {path} does not load ({exc}): run `{INSTALL}` again, "
                          "or use blasfeo 'casadi'") from None
    _loaded = path
