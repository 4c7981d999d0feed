"""Controllers and labellers by name, for every command that closes a loop on the rig.

Each role builds its own controller; this table only wires names to them, and
hands the expert to the actors' collection loop (which must not import the
labeller's code) as a :class:`common.roles.Labeller`.
"""
from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

from actors.baseline import BaselineController
from actors.mixture import MixtureController
from actors.collect import ControllerLabeller
from actors.policy import PATHS, NetworkController
from actors.sim.config import RigConfig
from common.files import mixture
from common.dynamics import PlateModel
from common.layout import Layout
from common.roles import Controller, Labeller
from deploy.errors import UsageError
from deploy.options import online_expert_config
from labeler.config import CLOCKS, TIMING_MODES, ExpertConfig, online

if TYPE_CHECKING:
    from labeler.privileged import Privilege

INFERENCE = ("auto", *PATHS)
"""``--inference`` choices: the fastest measured at start, or one path by name."""


@dataclass(frozen=True)
class ControllerOptions:
    """Which controller, and the settings of each kind."""

    name: str = "baseline"
    """One of :data:`CONTROLLERS`, or :data:`PRIVILEGED` (``labyrinth eval`` on the simulator only)."""
    model: str | None = None
    """Model file of the network controller (written by ``labyrinth train``)."""
    inference: str = "auto"
    """Inference path of the network controller: one of :data:`INFERENCE`."""
    mpc_timing: str = "realistic"
    """Timing mode of the MPC in closed loop: one of ``labeler.config.TIMING_MODES``."""
    mpc_latency_ms: tuple[float, float] = (0.0, 0.0)
    """Emulated extra latency of each MPC plan in the realistic mode, (mean, std) in ms (0: none)."""
    mpc_clock: str = "wall"
    """How the realistic mode times a solve: ``wall`` or ``cpu`` (the process's CPU time)."""
    mpc_expert: ExpertConfig = field(default_factory=online)
    """The MPC's settings (default ``labeler.config.online()``; ``--expert-config FILE``: the reference expert's
    defaults overridden by the file, e.g. deploy/experts/reference.json)."""

    @classmethod
    def from_args(cls, args: argparse.Namespace, name: str) -> "ControllerOptions":
        """The options for controller ``name`` from the flags of :func:`add_settings`."""
        return cls(name=name, model=args.model, inference=args.inference, mpc_timing=args.mpc_timing,
                   mpc_latency_ms=args.mpc_latency_ms or (0.0, 0.0), mpc_clock=args.mpc_clock,
                   mpc_expert=online_expert_config(args.expert_config))


Factory = Callable[[Layout, RigConfig, ControllerOptions], Controller]


def _baseline(layout: Layout, rig: RigConfig, options: ControllerOptions) -> Controller:
    return BaselineController(layout, rig.model)


def _network(layout: Layout, rig: RigConfig, options: ControllerOptions) -> Controller:
    """The network of a model file, or the mixture of experts of a mixture file (``labyrinth moe``)."""
    if not options.model:
        raise UsageError("--controller nn needs --model MODEL (a file written by `labyrinth train` or `labyrinth moe`)")
    policy = mixture.load_policy(options.model, board=layout.name)
    if isinstance(policy, mixture.MixtureWeights):
        return MixtureController(policy, layout, inference=options.inference)
    return NetworkController(policy, layout=layout, inference=options.inference)


def _expert(layout: Layout, rig: RigConfig, config: ExpertConfig, model: PlateModel | None = None):
    """The expert of ``config`` for the rig's period, planning with the nominal model (or ``model``: the privileged
    MPC's true one)."""
    from labeler.expert import Expert  # CasADi loads only for the MPC

    return Expert(layout, rig.model if model is None else model, config, dt=rig.dt)


def _mpc(layout: Layout, rig: RigConfig, options: ControllerOptions) -> Controller:
    from labeler.policy import MpcPolicy

    # The expert gets the nominal model (rig.model): the rig's true parameters stay in the rig.
    try:
        return MpcPolicy(_expert(layout, rig, options.mpc_expert), timing=options.mpc_timing, latency_ms=options.mpc_latency_ms,
                         clock=options.mpc_clock)
    except ValueError as exc:
        raise UsageError(f"{exc}; check --mpc-timing, --mpc-latency-ms and --mpc-clock") from None


def latency_ms(text: str) -> tuple[float, float]:
    """``MEAN[,STD]`` in milliseconds, for ``--mpc-latency-ms``."""
    try:
        parts = [float(p) for p in text.split(",")]
    except ValueError:
        parts = []
    if len(parts) not in (1, 2) or any(not (0 <= p < float("inf")) for p in parts):
        raise argparse.ArgumentTypeError(f"{text!r}: expected MEAN or MEAN,STD in ms, both >= 0 (e.g. 46,32)")
    return (parts[0], parts[1] if len(parts) == 2 else 0.0)


CONTROLLERS: dict[str, Factory] = {"baseline": _baseline, "mpc": _mpc, "nn": _network}
NAMES = tuple(sorted(CONTROLLERS))

PRIVILEGED = "mpc-privileged"
"""The MPC planning with each episode's true ball (:mod:`labeler.privileged`): it needs the simulator's truth, so
only ``labyrinth eval`` (a column) and ``labyrinth collect`` (a labeller or driver) build it."""

Truth = Callable[[], "Privilege"]
"""What the privileged MPC reads at each reset: the rig's truth of the episode just drawn."""


def simulator_truth(rig) -> Truth | None:
    """The reader of ball 0's drawn truth of a simulated rig (``rig.truth`` after each reset); None for a rig
    without one (a physical board)."""
    if not hasattr(rig, "truth"):
        return None
    from labeler.privileged import Privilege

    return lambda: Privilege(model=rig.truth.ball_model(0), lean=rig.truth.ball_lean(0))


def _for_each_episode(config: ExpertConfig) -> ExpertConfig:
    """``config`` for an expert built per episode (the privileged one's, for the episode's true model): its plan's
    functions on CasADi's virtual machine, since a new model is new code, which compiled would take a compile of
    about 45 s an episode (labeler/privileged.py); the same numbers, about a tenth slower."""
    return dataclasses.replace(config, nmpc=dataclasses.replace(config.nmpc, compiled=False))


def _privileged(layout: Layout, rig: RigConfig, options: ControllerOptions, truth: Truth | None) -> Controller:
    if truth is None:
        raise UsageError(f"{PRIVILEGED} plans with each episode's true rig parameters, which only the simulator "
                         "draws; run it on the simulated rig (--rig sim, the default), not on a physical board")
    from labeler.privileged import PrivilegedMpc

    policy = _mpc(layout, rig, options)  # the nominal expert until the first reset tells it the truth
    return PrivilegedMpc(policy, truth=truth,
                         expert=lambda model: _expert(layout, rig, _for_each_episode(options.mpc_expert), model))


def make(options: ControllerOptions, layout: Layout, rig: RigConfig, *, truth: Truth | None = None) -> Controller:
    """The controller ``options`` names; ``truth`` (from :func:`simulator_truth`) only for :data:`PRIVILEGED`."""
    if options.name == PRIVILEGED:
        return _privileged(layout, rig, options, truth)
    try:
        factory = CONTROLLERS[options.name]
    except KeyError:
        raise UsageError(f"unknown controller {options.name!r}; choose one of {list(NAMES)}") from None
    return factory(layout, rig, options)


def make_labeller(options: ControllerOptions, layout: Layout, rig: RigConfig, *, truth: Truth | None = None) -> Labeller:
    """The labeller of that name: for ``mpc`` the expert itself (its label for exactly the state, NMPC
    first, the linear MPC as fallback); for :data:`PRIVILEGED` that expert built for each episode's truth
    (``truth`` from :func:`simulator_truth`); a stateless controller answers with its own command."""
    if options.name == "mpc":
        return _expert(layout, rig, options.mpc_expert)
    if options.name == PRIVILEGED:
        if truth is None:
            raise UsageError(f"{PRIVILEGED} labels with each episode's true rig parameters, which only the simulator "
                             "draws; collect on the simulated rig")
        from labeler.privileged import PrivilegedLabeller

        return PrivilegedLabeller(_expert(layout, rig, options.mpc_expert), truth=truth,
                                  build=lambda model: _expert(layout, rig, _for_each_episode(options.mpc_expert), model))
    return ControllerLabeller(make(options, layout, rig, truth=truth))


def add_choice(parser: argparse.ArgumentParser, flag: str = "--controller", *, default: str | None = "baseline",
               help: str = "controller", privileged: bool = False) -> None:
    """A flag that names a controller, with the names as choices (and :data:`PRIVILEGED` with ``privileged``: a
    command on the simulated rig that passes :func:`simulator_truth`)."""
    names = (*NAMES, PRIVILEGED) if privileged else NAMES
    shown = f" (default: {default})" if default else ""
    parser.add_argument(flag, choices=names, default=default, help=f"{help}: one of {', '.join(names)}{shown}")


def add_settings(parser: argparse.ArgumentParser) -> None:
    """The settings of each kind of controller (once per command)."""
    defaults = ControllerOptions()
    nn = parser.add_argument_group("network controller (nn)")
    nn.add_argument("--model", metavar="MODEL", help="model file written by `labyrinth train`")
    nn.add_argument("--inference", default=defaults.inference, choices=INFERENCE,
                    help=f"inference path (default: {defaults.inference}, the fastest measured at start)")
    mpc = parser.add_argument_group("mpc controller")
    mpc.add_argument("--mpc-timing", choices=TIMING_MODES, default=defaults.mpc_timing,
                     help="realistic: plans and commands take effect after their measured solve time; "
                     f"ideal: computation takes no time (default: {defaults.mpc_timing})")
    mpc.add_argument("--mpc-latency-ms", type=latency_ms, metavar="MEAN[,STD]",
                     help="add an emulated latency to every plan in the realistic mode, drawn per plan (gamma, "
                     "seeded by the episode); 46,32 emulates the real rig's expert (default: none)")
    add_mpc_clock(mpc)
    add_expert_config(mpc)


def add_expert_config(parser: argparse._ActionsContainer) -> None:
    """``--expert-config FILE``: the MPC expert's settings over the online expert's defaults."""
    parser.add_argument("--expert-config", metavar="FILE",
                        help="JSON file of the MPC expert's settings over the reference expert's (ExpertConfig; "
                        "deploy/experts/: reference.json, fast.json, fast-haswell.json; default: none, the default "
                        "expert, labeler.config.online())")


def add_mpc_clock(parser: argparse._ActionsContainer) -> None:
    """``--mpc-clock``: how the MPC's realistic mode times a solve (for ``sim`` and ``eval`` alike)."""
    default = ControllerOptions().mpc_clock
    parser.add_argument("--mpc-clock", choices=CLOCKS, default=default,
                        help="how the realistic mode times a solve: wall time, or the process's CPU time, which other "
                        f"processes on a shared machine do not inflate (default: {default})")


def describe(controller: Controller) -> dict:
    """Extra summary fields a controller reports about itself (e.g. its timing mode)."""
    return controller.describe()
