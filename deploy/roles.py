"""The options each role process is told: what ``labyrinth learner``, ``labeler``, ``actor``, ``fake-rig`` and
``router`` run with, as frozen values.

Either the command line builds them (``*.from_args``, a role started by hand), or a launcher does
(``labyrinth dagger``, deploy/online_run.py) and hands the whole value to its child in one settings file
(deploy/options.py: ``--settings``). They sit below the commands, so that the launcher and the benches build
them without reaching up into a command.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
from dataclasses import dataclass, field

from actors.rig_actor import ActorConfig
from actors.ros.config import RosRigConfig
from actors.ros.fake_cyberrunner import CLOCKS
from actors.sim.config import RigConfig
from common import config
from common.wire.transport import DEFAULT_ENDPOINT, TransportConfig
from deploy import net, options
from deploy.errors import UsageError
from labeler.config import ExpertConfig, online
from learner.config import LearnerConfig


@dataclass(frozen=True)
class LearnerOptions:
    """Everything ``labyrinth learner`` is told."""

    run_id: str
    """The run it learns for."""
    layout: str
    """The board: a built-in name or a layout file."""
    config: LearnerConfig
    """How it retrains: the defaults, ``--config``, then ``--increment`` and ``--device``."""
    transport: TransportConfig
    """How to reach the router."""
    run_dir: str | None = None
    """Where the dataset shards and weights go."""
    resume: str | None = None
    """Go on from the learner that stopped (or died) in this run directory."""
    init: str | None = None
    """The model to start from."""
    threads: int | None = None
    """Torch CPU threads (None: torch's choice)."""
    name: str | None = None
    """The process name (None: learner-HOST-PID)."""
    supervisor: str | None = None
    """The liveliness key of the process that started this one (None: none watched)."""

    def __post_init__(self) -> None:
        options.check_counts(self, at_least_one=("threads",))

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "LearnerOptions":
        cfg = learner_config(args.config, increment=args.increment, device=args.device)
        return cls(run_id=net.required_run_id(args.run_id), layout=args.layout, config=cfg, transport=net.transport_config(args),
                   run_dir=args.run_dir, resume=args.resume, init=args.init, threads=args.threads, name=args.name,
                   supervisor=args.supervisor)


def learner_config(path: str | None, *, increment: int | None = None, device: str | None = None,
                   base: LearnerConfig | None = None) -> LearnerConfig:
    """``base`` (default: LearnerConfig's defaults), then the JSON file at ``path``, then ``--increment`` and
    ``--device``."""
    cfg = config.load(LearnerConfig, path, base=base)
    overrides: dict = {}
    if increment is not None:
        overrides["increment_samples"] = increment
    if device is not None:
        overrides["train"] = {"device": device}
    return config.merge(cfg, overrides, "command line") if overrides else cfg


def default_labelers() -> int:
    return max(1, (os.cpu_count() or 2) - 1)


@dataclass(frozen=True)
class LabelerOptions:
    """Everything ``labyrinth labeler`` is told."""

    run_id: str
    """The run whose states it labels."""
    layout: str
    """The board: a built-in name or a layout file."""
    rig: RigConfig
    """The rig whose model the experts plan on: the preset, ``--rig-config``, flags."""
    transport: TransportConfig
    """How to reach the router."""
    labelers: int = 1
    """Expert workers, one CPU each."""
    max_in_flight: int = 2
    """Calls in flight per worker."""
    ray_address: str | None = None
    """The Ray cluster to join (None: start a local Ray)."""
    local: bool = False
    """Label in this process, without Ray."""
    name: str | None = None
    """The process name (None: labeler-HOST-PID)."""
    run_dir: str | None = None
    """Where its journal and counters are kept, so that its totals span its restarts (None: not kept)."""
    stand_in_ms: float | None = None
    """Benchmarks only: stand-in experts that answer each state after this many ms asleep (labeler/standin.py)."""
    incarnation: int = 0
    """Its restart count (0: a first start, which begins a new journal)."""
    supervisor: str | None = None
    """The liveliness key of the process that started this one (None: none watched)."""
    expert: ExpertConfig = field(default_factory=online)
    """The experts' settings (default ``labeler.config.online()``; ``--expert-config FILE``: the reference expert's
    defaults overridden by the file)."""

    def __post_init__(self) -> None:
        options.check_counts(self, at_least_one=("labelers", "max_in_flight"), non_negative=("incarnation",),
                             positive=("stand_in_ms",))

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "LabelerOptions":
        return cls(run_id=net.required_run_id(args.run_id), layout=args.layout, rig=options.RigOptions.from_args(args).config(),
                   transport=net.transport_config(args), labelers=args.labelers, max_in_flight=args.max_in_flight,
                   ray_address=args.ray_address, local=args.local, name=args.name, run_dir=args.run_dir,
                   stand_in_ms=args.stand_in_ms, incarnation=args.incarnation, supervisor=args.supervisor,
                   expert=options.online_expert_config(args.expert_config))


ACTOR_FLAGS = options.ConfigFlags(ActorConfig)
"""A flag per ActorConfig field: ``--batch``, ``--beta``, ``--label-every``, ``--realtime``, ``--deadline-ms`` ..."""


@dataclass(frozen=True)
class ActorOptions:
    """Everything ``labyrinth actor`` is told."""

    run_id: str
    """The run it drives for."""
    layout: str
    """The board: a built-in name or a layout file."""
    actor: ActorConfig
    """How it drives, streams and waits: the defaults, then the flags; realtime on a board."""
    rig: RigConfig
    """The simulated rig, or the model of the physical one: the preset, ``--rig-config``, flags."""
    transport: TransportConfig
    """How to reach the router."""
    ros: RosRigConfig | None = None
    """The physical rig's ROS 2 settings with ``--rig ros`` (None: the simulated rig)."""
    name: str | None = None
    """The rig's name, unique in the run (default: rig-0; for a fleet, the prefix of its rigs' names, default rig)."""
    rigs: int = 1
    """Simulated rigs this actor drives, each a rig of its own (NAME-0, NAME-1, ...): a fleet."""
    incarnation: int = 0
    """This rig's restart count: the process is NAME.K, with its own batch numbers and episode seeds."""
    init: str | None = None
    """The model to start from (None: a random network seeded by ``actor.seed``)."""
    inference: str = "auto"
    """The network's inference path."""
    evaluate: int | None = None
    """Be the evaluator: this many held-out episodes per new version (None: the rig actor)."""
    run_dir: str | None = None
    """Where the rig's counters are kept, so that they span its restarts (None: not kept)."""
    supervisor: str | None = None
    """The liveliness key of the process that started this one (None: none watched)."""

    def __post_init__(self) -> None:
        options.check_counts(self, at_least_one=("rigs", "evaluate"), non_negative=("incarnation",))

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "ActorOptions":
        physical = options.RosOptions.from_args(args)
        ros = physical.config() if physical.rig == "ros" else None
        actor = ACTOR_FLAGS.apply(ACTOR_FLAGS.overrides(args))
        if ros is not None:
            actor = dataclasses.replace(actor, realtime=True)  # a board cannot wait
        return cls(run_id=net.required_run_id(args.run_id), layout=args.layout, actor=actor,
                   rig=options.RigOptions.from_args(args).config(), transport=net.transport_config(args), ros=ros,
                   name=args.name, rigs=args.rigs, incarnation=args.incarnation, init=args.init, inference=args.inference,
                   evaluate=args.evaluate, run_dir=args.run_dir, supervisor=args.supervisor)


@dataclass(frozen=True)
class FakeRigOptions:
    """Everything ``labyrinth fake-rig`` is told."""

    layout: str
    """The board: a built-in name or a layout file."""
    rig: RigConfig
    """The simulated rig behind the interface: the preset, ``--rig-config``, flags."""
    ros: RosRigConfig
    """The real rig's ROS 2 names it serves."""
    transport: TransportConfig
    """How to reach the router."""
    seed: int = 0
    """Seed of the first episode."""
    clock: str = "realtime"
    """``realtime`` (the camera's rate, commands held) or ``lockstep`` (one step per command)."""
    supervisor: str | None = None
    """The liveliness key of the process that started this one (None: none watched)."""

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise ValueError(f"clock {self.clock!r}: one of {', '.join(CLOCKS)}")
        options.check_counts(self, non_negative=("seed",))

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "FakeRigOptions":
        return cls(layout=args.layout, rig=options.RigOptions.from_args(args).config(),
                   ros=options.RosOptions.from_args(args).config(), transport=net.transport_config(args),
                   seed=args.seed, clock=args.clock, supervisor=args.supervisor)


@dataclass(frozen=True)
class RouterOptions:
    """Everything ``labyrinth router`` is told."""

    transport: TransportConfig
    """Where it listens, what it connects to, and how sessions prove who they are (``mode`` is ``router``)."""
    acl: str | None = None
    """A file of Zenoh's access_control section (JSON5) to enforce instead of the roles' (None: the roles' over
    tls/ or passwords, else none)."""
    insecure: bool = False
    """Listen off loopback without TLS or access control."""
    supervisor: str | None = None
    """The liveliness key of the process that started this one (None: none watched)."""

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "RouterOptions":
        try:
            cfg = TransportConfig(mode="router", connect=tuple(args.connect or ()),
                                  listen=tuple(args.listen or (DEFAULT_ENDPOINT,)), config_file=args.zenoh_config,
                                  lease_ms=args.lease_ms, identity=args.identity, **net.auth_fields(args))
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        return cls(transport=cfg, acl=args.acl, insecure=args.insecure, supervisor=args.supervisor)

    @classmethod
    def on(cls, listen: str, *, supervisor: str | None = None) -> "RouterOptions":
        """A router on loopback at ``listen``, as a launcher starts it (this environment's certificates, if any)."""
        return cls(transport=TransportConfig(mode="router", connect=(), listen=(listen,)), supervisor=supervisor)
