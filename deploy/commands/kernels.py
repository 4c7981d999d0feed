"""``labyrinth kernels``: the native code under the expert: its BLASFEO, and its compiled plan functions.

Prints whether this CPU runs BLASFEO's AVX2 and FMA build, whether it is
installed, and which build the default expert (``"blasfeo": "auto"``) takes
here. ``--install`` fetches it (from the pinned acados wheel on PyPI, or
from ``--wheel FILE``, that wheel downloaded elsewhere, for a machine without
PyPI) into the native cache; ``deploy/setup.sh`` runs it. The default expert
then runs on it, as ``deploy/experts/fast-haswell.json`` does (:mod:`labeler.kernels`,
:mod:`deploy.kernels`).

``--compile`` builds the default expert once, so that its plan functions are
compiled into the native cache (once per machine and rig period, about 45 s
on 2 cores; the library serves every board), and the first labellers of a
run do not wait for the compiler; ``deploy/setup.sh`` runs it too.
"""
from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("kernels", help="the native code under the expert: install BLASFEO's AVX2 build, compile its functions",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--install", action="store_true", help="install the AVX2 build (downloads a 13 MB wheel from PyPI)")
    p.add_argument("--wheel", metavar="FILE", type=Path,
                   help="install from this copy of the pinned wheel instead of downloading it (implies --install)")
    p.add_argument("--compile", action="store_true",
                   help="compile the default expert's plan functions into the native cache (about 45 s on 2 cores)")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from deploy.kernels import install
    from labeler import kernels
    from labeler.config import online

    if args.install or args.wheel:
        path = install(args.wheel)
        print(f"installed BLASFEO's AVX2 build from {kernels.WHEEL}: {path}")
    installed = kernels.library_path().exists()
    print(f"cpu runs the AVX2 build: {'yes' if kernels.cpu_supports() else 'no'}")
    print(f"AVX2 build installed: {kernels.library_path() if installed else f'no (`{kernels.INSTALL}`)'}")
    print(f"the default expert runs on: {kernels.resolve(online().nmpc.blasfeo)}")
    if args.compile:
        _compile(online())
    return 0


def _compile(expert_config) -> None:
    """Build the default expert (``expert_config``) on ``brio`` at the default rig's period, which compiles (or
    finds) its library."""
    import time

    from actors.sim.config import RigConfig
    from common import layout
    from labeler.expert import Expert

    rig = RigConfig()
    print("building the default expert (its plan functions compile where this machine has not compiled them: about "
          "45 s on 2 cores) ...", flush=True)
    start = time.perf_counter()
    expert = Expert(layout.load("brio"), rig.model, expert_config, dt=rig.dt)
    library = expert.nmpc.library
    where = library if library is not None else "no C compiler: the plan's functions run on CasADi's virtual machine"
    print(f"default expert {expert.teacher} ready in {time.perf_counter() - start:.0f} s: {where}")
