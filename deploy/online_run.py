"""``labyrinth dagger``'s wiring: the whole online pipeline on one machine, watched to its end.

The topology: an embedded Zenoh router (or ``--connect`` to one), and the
roles as separate processes that talk only over Zenoh — the learner, the
labeller service (a Ray pool), the rig actor and the evaluator. This module
starts them, watches their metrics and evaluations, ends the run at the
first of K increments, a target distance or the time budget, stops the roles
in order (actor, then labeller, then learner, each draining what it holds),
reconciles their totals, and returns what the run came to, a
:class:`deploy.run_summary.RunSummary`. :func:`deploy.run_end.finish` ends it
from there (the final model, the final comparison, the curve, summary.json).
"""
from __future__ import annotations

import dataclasses
import fcntl
import hashlib
import json
import logging
import os
import signal
import sys
import threading
import time
import uuid
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from actors.rig_actor import ActorConfig
from actors.ros.config import RosRigConfig
from actors.sim import presets
from actors.sim.config import RigConfig
from common.wire import metrics as m
from common.files import modelfile
from common import wire
from common.wire.keys import Keys
from common.wire.messages import STOP, Control, EvalResult, Metrics, Weights
from common.wire.seal import RUN_KEY_FILE, RunSeal
from common.wire.transport import Bus, TransportConfig, open_session, router_config
from labeler.config import ExpertConfig, online
from deploy import delivery, net, supervision
from deploy.errors import UsageError
from deploy.drill import FaultDrill, Outsider
from deploy.launch import Launcher
from deploy.roles import ActorOptions, FakeRigOptions, LabelerOptions, LearnerOptions, RouterOptions
from deploy.recovery import RestartPolicy, Restarts, RoleFailed
from deploy.run_summary import Counts, Episodes, Evaluation, Increment, Recipe, RunSummary, WhereTimeGoes
from learner.config import LearnerConfig

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DaggerOptions:
    """One online DAgger run on one machine: when it ends, what it evaluates, and what each role is handed.

    ``labyrinth dagger`` has a flag for each scalar field (:data:`COMMAND_SET` it sets itself). Each role is
    handed its whole options value, built from these, as one JSON file, RUN_DIR/config/NAME.json, which it reads
    with ``--settings`` (its only flag).
    """

    layout: str = "brio"
    """The board: a built-in name or a layout JSON file."""
    labelers: int = 1
    """MPC expert workers of the labeller service, one CPU each (labyrinth dagger: this machine's cores minus one)."""
    max_in_flight: int = 2
    """Labeller calls in flight per worker."""
    stand_in_ms: float | None = None
    """Benchmarks of the pipeline only (labyrinth bench fleet): stand-in labellers that answer each state after this
    many ms asleep, instead of the MPC (their labels are no expert's)."""
    actors: int = 1
    """Actor processes the fleet is spread over (its rigs shared out between them): one process steps its rigs on
    one core, at some 4-5 ms of CPU per label on this project's machine, so a pool that labels faster than one
    process can drive needs more."""
    rigs: int | None = None
    """Simulated rigs the actor drives at once, a fleet (default: enough that the labellers never wait, each
    labeller's calls in flight and two more, plus two; a physical rig is one rig)."""
    threads: int | None = None
    """Torch CPU threads of the learner (default: the cores the labellers leave, at least one)."""
    increments: int | None = None
    """End after this many retrainings (default: no such end)."""
    until_distance: float | None = 1.0
    """End when the network's evaluated average distance reaches this (0: no such end)."""
    budget_s: float = 1500.0
    """End after this many seconds."""
    eval_episodes: int = 6
    """Held-out episodes per evaluated version (the run ends at the first version whose episodes all reach the goal,
    with ``until_distance`` 1: on three, versions that reached the goal in 80-87 % of 15 fresh seeds ended two of
    five runs, docs/results.md)."""
    final_episodes: int = 3
    """Held-out episodes of the final network-against-expert table (0 skips it; the expert's episodes are slow)."""
    fake_rig: bool = False
    """With the rig on ROS 2: also start labyrinth fake-rig (the simulator behind the real rig's ROS 2 interface),
    to try the physical pipeline without a board."""
    restarts: int = 3
    """Restarts per role when its process dies (0: a role that dies ends the run)."""
    restart_backoff_s: float = 1.0
    """Wait before a role's first restart, doubling with each further one (at most 30 s)."""
    rss_every_s: float = 60.0
    """How often the resident memory of every role is sampled for the summary."""
    run_dir: Path | None = None
    """Where everything goes (None: runs/RUN_ID)."""
    run_id: str = field(default_factory=lambda: net.run_id(None))
    """The run's id: every key of the run lives under labyrinth/RUN_ID/ (default: from the time, and a random
    suffix)."""
    connect: tuple[str, ...] = ()
    """The router to join (empty: an embedded one, on ``listen``)."""
    listen: str | None = None
    """The embedded router's endpoint (None: a free port on 127.0.0.1, chosen as the run starts)."""
    init: str | None = None
    """The model every role starts from (None: a random network)."""
    run_key: str | None = None
    """The run's key file (common.wire.seal), for roles started elsewhere by hand with the same one (None: a new secret
    per run, in RUN_DIR/run.key)."""
    verbose: int = 0
    """The roles' log level (-v count)."""
    progress: bool = True
    """Print a progress line every 2 s."""
    router_process: bool = False
    """Run the router as a supervised process of its own instead of inside this one (a drill kills it)."""
    faults: tuple[str, ...] = ()
    """A fault drill: SIGKILL these in turn (deploy.drill.FAULTS), then end the run ``settle_s`` after the last."""
    fault_gap_s: float = 15.0
    """Seconds between one fault's recovery and the next fault."""
    settle_s: float = 20.0
    """Seconds a drill runs on after its last fault recovered."""
    actor: ActorConfig = ActorConfig(beta=1.0, beta_rounds=15, label_every=2)
    """The rig actor's settings: the expert drives at first (beta 1, falling to 0 over 15 versions) and every second
    visited state is labelled."""
    rig: RigConfig = presets.preset(presets.DEFAULT)
    """The rig: the simulated one the actor and the evaluator drive, and the model the labellers plan on."""
    ros: RosRigConfig | None = None
    """The physical rig's ROS 2 settings, for the rig actor only (None: the simulated rig): the evaluator keeps to
    the simulator (one board cannot serve both), and the labellers plan on the rig's model either way."""
    learner: LearnerConfig = LearnerConfig()
    """How the learner retrains."""
    expert: ExpertConfig = field(default_factory=online)
    """The expert: the labellers' settings, and the MPC of the final comparison (``--expert-config FILE``; default
    the default expert, ``labeler.config.online()``)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "run_dir", Path(f"runs/{self.run_id}") if self.run_dir is None else Path(self.run_dir))
        if self.until_distance == 0:
            object.__setattr__(self, "until_distance", None)  # 0 on the command line: no such end
        for name in ("labelers", "max_in_flight", "actors", "rigs", "threads", "increments", "eval_episodes"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"dagger: {name} must be at least 1, got {value}")
        for name in ("final_episodes", "restarts", "restart_backoff_s"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise ValueError(f"dagger: {name} must be >= 0, got {value}")
        for name in ("budget_s", "rss_every_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"dagger: {name} must be positive, got {getattr(self, name)}")
        if self.fake_rig and self.ros is None:
            raise ValueError("dagger: fake_rig stands in for a physical board: use it with the rig on ROS 2 (--rig ros)")
        if self.rigs is not None and self.rigs > 512:
            raise ValueError(f"dagger: --rigs {self.rigs}: one actor process drives at most 512 rigs")
        if self.ros is not None and self.actors != 1:
            raise ValueError(f"dagger: --actors {self.actors} with the rig on ROS 2: a physical rig is one rig")
        if self.ros is not None and self.rigs not in (None, 1):
            raise ValueError(f"dagger: --rigs {self.rigs} with the rig on ROS 2: a physical rig is one rig")

    @property
    def seed(self) -> int:
        """The first training episode's seed (the actor's; the fake rig's too)."""
        return self.actor.seed

    @property
    def fleet(self) -> int:
        """Rigs the actor drives: ``rigs``, or one on a physical board, or :func:`default_fleet`."""
        if self.ros is not None:
            return 1
        return self.rigs or default_fleet(self.labelers, self.max_in_flight)

    @property
    def learner_threads(self) -> int:
        """The learner's torch CPU threads: ``threads``, or the cores the labellers leave (at least one)."""
        return self.threads or max(1, (os.cpu_count() or 2) - self.labelers)

    @property
    def recipe(self) -> Recipe:
        """The learning recipe as the roles run it (inputs, labels, beta, training), for the summary."""
        return Recipe.of(self.actor, self.learner)


INCREMENTS_EVAL_WAIT_S = 60.0
"""How long a run of ``--increments K`` waits for version K's evaluation before it ends without it."""


def increments_done(published: list[dict], evals: dict, increments: int, elapsed: float,
                    wait_s: float = INCREMENTS_EVAL_WAIT_S) -> bool:
    """Whether a run of ``increments`` retrainings is done: the ``increments``-th version published (rows in order,
    each with its ``version`` and ``wall_s``) and evaluated, or waited for ``wait_s``. The versions the learner
    publishes meanwhile do not move the end on: waiting on the newest instead ran a 16-increment run with the fast
    expert on to 18, its learner outrunning the evaluator."""
    if len(published) < increments:
        return False
    kth = published[increments - 1]
    return kth["version"] in evals or elapsed - kth["wall_s"] > wait_s


COMMAND_SET = ("run_dir", "run_id", "connect", "listen", "init", "run_key", "verbose", "progress", "router_process", "faults",
               "fault_gap_s", "settle_s")
"""The fields a command sets itself (its own flags, the drill's), which get no flag of their own."""


@dataclass
class Watch:
    """What the launcher has heard from the run."""

    started: float = field(default_factory=time.time)
    metrics: dict = field(default_factory=dict)
    """process -> its newest report (:class:`common.wire.messages.Metrics`)."""
    weights: list = field(default_factory=list)
    """One row per version published: version, samples, wall_s, train_s, loss."""
    evals: dict = field(default_factory=dict)
    """version -> EvalResult."""
    at_first_increment: dict = field(default_factory=dict)
    """The labeller's figures when the first version came (the pool's busy fraction is measured from there on too)."""
    lock: threading.Lock = field(default_factory=threading.Lock)

    def newest(self, role: str) -> dict[str, Metrics]:
        """Lineage -> the newest report of ``role``'s lineage (a restarted process carries its predecessors'
        counters, so only the newest process of each lineage counts)."""
        with self.lock:
            out: dict[str, Metrics] = {}
            for msg in self.metrics.values():
                if msg.role == role and (msg.lineage not in out or msg.time >= out[msg.lineage].time):
                    out[msg.lineage] = msg
            return out

    def latest(self, role: str) -> dict:
        """``role``'s figures now: its totals added up over its lineages, the other figures of the last one."""
        return _sum([msg.values for _, msg in sorted(self.newest(role).items())])

    def processes(self, role: str) -> set[str]:
        """Every process of ``role`` heard from."""
        with self.lock:
            return {process for process, msg in self.metrics.items() if msg.role == role}


_SUMMED = {m.STATES_VISITED, m.STATES_SENT, m.DROPPED, m.UNDELIVERED, m.LABELLED, m.FAILED, m.STORED, m.REJECTED, m.WARM,
           m.BUSY_S, m.FALLBACK, m.EXPERT_STEPS, m.EXPERT_LATE, m.EPISODES, m.GOALS, m.FALLS, m.TIMEOUTS,
           m.EXPIRED, m.LABELS_LATE}
"""Totals that add up over processes of one role; other figures are taken from the last process heard."""


class OnlineRun:
    """Start, watch and stop one pipeline."""

    def __init__(self, options: DaggerOptions):
        self.o = options
        self.keys = Keys(options.run_id)
        self.run_dir = Path(options.run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._hold_run_dir()
        self.watch = Watch()
        self.launcher = Launcher(self.run_dir, verbose=options.verbose)
        self._jsonl = open(self.run_dir / "metrics.jsonl", "a")
        self._jsonl_lock = threading.Lock()
        self.end_reason = ""
        self.failure: str | None = None
        """What went wrong, when a role failed (the run still stops the others and reports)."""
        self.interrupted: str | None = None
        """The signal (SIGINT, SIGTERM) that asked the run to end early, if one did."""
        self.restarts = Restarts(self.launcher, RestartPolicy(tries=options.restarts, backoff_s=options.restart_backoff_s,
                                                              max_backoff_s=max(30.0, options.restart_backoff_s)),
                                 handed=self._restart_options)
        self._weights_decoder = wire.Decoder(Weights, where="dagger weights")
        self._run_key: str | None = None
        """The run key file's path (set by _run_seal), handed to every role in its transport settings."""
        self.listen = options.listen or f"tcp/127.0.0.1:{net.free_port()}"
        """The embedded router's endpoint."""
        outsider = Outsider(endpoint=options.connect[0] if options.connect else self.listen, run_id=self.keys.run,
                            layout=options.layout, run_dir=self.run_dir, refused=self._weights_refusals)
        self.drill = FaultDrill(tuple(options.faults), self.launcher, self.watch, gap_s=options.fault_gap_s,
                                outsider=outsider) if options.faults else None
        self.rss: list[dict] = []
        """Resident memory (MB) of each role's process group, sampled every ``rss_every_s``."""
        self.process = f"dagger-{uuid.uuid4().hex[:6]}"
        """This supervisor's process name: the roles it starts watch its liveliness token."""
        self.weights_refused: Counter = Counter()
        """Weights messages not counted as increments, by reason (stale, checksum, model, ledger)."""
        self._newest_version = -1
        from common import layout as layouts

        self.board = layouts.load(options.layout).name

    def _restart_options(self, child):
        """The options a restarted role is handed: the learner resumes from the run directory; an actor, the
        evaluator and the labeller service count one incarnation more (None: the same options again)."""
        if child.command == "learner":
            return dataclasses.replace(child.options, resume=str(self.run_dir))
        if child.command in ("actor", "labeler"):
            return dataclasses.replace(child.options, incarnation=child.incarnation + 1)
        return None

    def _on_signal(self, name: str) -> None:
        self.interrupted = name
        print(f"dagger: {name}: stopping the roles in order, keeping what they hold "
              "(send it again to stop at once)", file=sys.stderr, flush=True)

    def _catch_signals(self) -> dict:
        """SIGINT and SIGTERM end the run like its budget would (roles stopped in order, summary written),
        a second one at once; returns the handlers to restore."""
        if threading.current_thread() is not threading.main_thread():
            return {}
        return net.on_signals(self._on_signal, again_raises=(signal.SIGINT, signal.SIGTERM))

    # -- callbacks (Zenoh's threads) ------------------------------------------
    def _write(self, record: dict) -> None:
        with self._jsonl_lock:
            self._jsonl.write(json.dumps(record) + "\n")

    def _on_metrics(self, msg: Metrics) -> None:
        with self.watch.lock:
            known = self.watch.metrics.get(msg.process)
            if known is None or not known.final:  # a process's totals are its last word
                self.watch.metrics[msg.process] = msg
        self._write({"type": "metrics", "role": msg.role, "process": msg.process, "time": msg.time,
                     "final": msg.final, "values": msg.values})

    def _on_weights(self, msg: Weights) -> None:
        """One row per version the run's own learner published. Only weights sealed by this run's processes get
        here (common.wire.seal); of those, a version no newer than the newest counted, a model that does not match its
        checksum, is not a network for the board, or claims more samples than the learner's ledger holds is not an
        increment: counted by reason, logged once per reason."""
        why = self._refusal(msg)
        if why is not None:
            reason, detail = why
            self.weights_refused[reason] += 1
            if self.weights_refused[reason] == 1:
                log.error("dagger: weights v%d not counted (%s): %s; further ones of this kind are counted in the "
                          "summary's weights_refused", msg.version, reason, detail)
            return
        self._newest_version = msg.version
        if not self.watch.weights:
            self.watch.at_first_increment = self.watch.latest("labeler")
        row = {"version": msg.version, "samples": msg.samples, "wall_s": round(msg.time - self.watch.started, 2),
               "train_s": round(msg.train_s, 2), "loss": msg.loss}
        with self.watch.lock:
            self.watch.weights.append(row)
        self._write(dict(row, type="weights"))

    def _weights_refusals(self) -> int:
        """Payloads on the weights key this supervisor did not count: refused by the seal or the decoder, or by
        its own checks."""
        return self._weights_decoder.rejected_total + sum(self.weights_refused.values())

    def _refusal(self, msg: Weights) -> tuple[str, str] | None:
        """Why ``msg`` is not an increment of this run's learner, or None."""
        if msg.version <= self._newest_version:
            return "stale", f"v{msg.version} is no newer than v{self._newest_version}, the newest counted"
        if hashlib.sha256(msg.model).hexdigest() != msg.sha256:
            return "checksum", "the model's bytes do not match their SHA-256"
        train = self.o.learner.train
        try:
            policy = modelfile.loads(msg.model, source=f"weights v{msg.version}", board=self.board)
        except modelfile.ModelFileError as exc:
            return "model", str(exc)
        arch = policy.architecture
        if (arch.features, tuple(arch.hidden)) != (train.features, tuple(train.hidden)):
            return "model", (f"a network of {arch.features} inputs and hidden layers {list(arch.hidden)}; this run's "
                             f"learner trains {train.features} inputs and {list(train.hidden)}")
        if policy.meta.policy_version != msg.version or policy.meta.dataset_size != msg.samples:
            return "model", (f"the model file says v{policy.meta.policy_version} on {policy.meta.dataset_size} samples, "
                             f"the message v{msg.version} on {msg.samples}")
        ledger = self.run_dir / "data"
        if (ledger / "batches.jsonl").exists():  # the learner writes here when this dagger started it
            rows = sum(n for _, _, n in delivery.read_ledger(ledger))
            if msg.samples > rows:
                return "ledger", f"trained on {msg.samples} samples, but the learner's ledger holds {rows} rows"
        return None

    def _on_eval(self, msg: EvalResult) -> None:
        with self.watch.lock:
            self.watch.evals[msg.version] = msg
        self._write({"type": "eval", "version": msg.version, "samples": msg.samples, "distance": msg.distance,
                     "success_rate": msg.success_rate, "statuses": list(msg.statuses),
                     "wall_s": round(msg.time - self.watch.started, 2)})

    # -- the run ----------------------------------------------------------------
    def execute(self) -> RunSummary:
        o = self.o
        seal = self._run_seal()
        if o.router_process and not o.connect:
            self.launcher.start("router", RouterOptions.on(self.listen))
            session, connect = self._open_client((self.listen,)), (self.listen,)
        elif not o.connect:
            session, connect = open_session(router_config(self.listen)), (self.listen,)
        else:
            session, connect = open_session(TransportConfig(connect=o.connect, identity="dagger")), o.connect
        try:
            self._refuse_live_run(session, connect)
            bus = Bus(session, self.keys, role="dagger", process=self.process, seal=seal)
            self._refuse_live_run(session, connect, own=self.keys.alive("dagger", self.process))
        except BaseException:
            if "bus" in locals():
                bus.close()
            elif not session.is_closed():
                session.close()
            self.launcher.stop_all()
            self._jsonl.close()
            self._lock_file.close()
            raise
        self._bus = bus
        handlers = self._catch_signals()
        try:
            bus.subscribe(self.keys.all_metrics, wire.Decoder(Metrics, where="dagger metrics"), self._on_metrics)
            bus.subscribe(self.keys.weights, self._weights_decoder, self._on_weights)
            if self.drill is not None and "forged-weights" in o.faults:
                from deploy.attacks import Forger

                self.drill.outsider.forger = Forger(self.drill.outsider.endpoint, self.keys)
            bus.subscribe(self.keys.eval, wire.Decoder(EvalResult, where="dagger eval"), self._on_eval)
            control = bus.publisher(self.keys.control)
            self._start_roles(connect)
            try:
                self._watch_until_done()
            except RoleFailed as exc:
                # Stop the others in order anyway: what they hold (labels in flight, shards) is kept.
                self.failure = str(exc)
                self.end_reason = f"the {exc.role} process failed"
                log.error("dagger: %s", exc)
            self._stop_roles(bus, control)
        finally:
            for sig, handler in handlers.items():
                signal.signal(sig, handler)
            self.launcher.stop_all()
            if self.drill is not None and self.drill.outsider.forger is not None:
                self.drill.outsider.forger.close()
            bus.close()
            self._jsonl.close()
            self._lock_file.close()  # the run directory is free again
        return self.summary()

    def _hold_run_dir(self) -> None:
        """Hold RUN_DIR/dagger.lock for this run: a second dagger on the same run directory is refused."""
        self._lock_file = open(self.run_dir / "dagger.lock", "a+")
        try:
            fcntl.flock(self._lock_file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock_file.close()
            raise UsageError(f"dagger: {self.run_dir} is held by another labyrinth dagger that is running; give this "
                             "run its own --run-dir (or wait for that one to end)") from None
        self._lock_file.seek(0)
        self._lock_file.truncate()
        self._lock_file.write(f"{os.getpid()}\n")
        self._lock_file.flush()

    def _run_seal(self) -> RunSeal:
        """The run's seal (common.wire.seal): the key file given, or a new secret in RUN_DIR/run.key; the roles it
        starts are handed its path in their transport settings."""
        if self.o.run_key:
            seal, path = RunSeal.load(self.o.run_key), Path(self.o.run_key).resolve()
        else:
            seal = RunSeal.generate()
            path = seal.save(self.run_dir / RUN_KEY_FILE).resolve()
        self._run_key = str(path)
        log.info("dagger: run %s sealed with key %s (%s)", self.keys.run, seal.fingerprint, path)
        return seal

    def _refuse_live_run(self, session, connect: tuple[str, ...], *, own: str | None = None) -> None:
        """A UsageError if processes of this run id are live on the router already (with ``own``: another
        supervisor besides this one, two daggers started at once), before this run starts any role."""
        key = self.keys.all_alive if own is None else self.keys.all_alive_of("dagger")
        others = [k for k in supervision.live(session, key) if k != own]
        if others:
            names = ", ".join("/".join(k.split("/")[-2:]) for k in others[:6]) + (" ..." if len(others) > 6 else "")
            raise UsageError(f"dagger: run {self.keys.run} is already live on {', '.join(connect)} ({names}); give "
                             f"this run another --run-id, or watch that one with `labyrinth monitor --run-id "
                             f"{self.keys.run}`")

    def _open_client(self, connect: tuple[str, ...], timeout_s: float = 30.0):
        """A client session to a router this run just started (it takes a moment to listen)."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return open_session(TransportConfig(connect=connect, identity="dagger"))
            except Exception:  # noqa: BLE001 - TransportError until the router listens
                if time.monotonic() > deadline or self.launcher.dead():
                    raise
                time.sleep(0.3)

    def _start_roles(self, connect: tuple[str, ...]) -> None:
        """Start every role, each handed its whole options value in RUN_DIR/config/NAME.json (deploy.launch)."""
        o, run, run_dir = self.o, self.keys.run, str(self.run_dir)  # run_dir: where each role keeps what its restart goes on from
        # Where every child meets, and whose liveliness it watches: each role stops when this process is gone.
        transport = TransportConfig(connect=tuple(connect), run_key=self._run_key)
        supervisor = self.keys.alive("dagger", self.process)
        self.launcher.start("learner", LearnerOptions(
            run_id=run, layout=o.layout, config=o.learner, transport=transport, run_dir=run_dir, init=o.init,
            threads=o.learner_threads, supervisor=supervisor))
        self.launcher.start("labeler", LabelerOptions(
            run_id=run, layout=o.layout, rig=o.rig, transport=transport, labelers=o.labelers,
            max_in_flight=o.max_in_flight, run_dir=run_dir, stand_in_ms=o.stand_in_ms, supervisor=supervisor,
            expert=o.expert))
        if o.fake_rig:
            self.launcher.start("fake-rig", FakeRigOptions(layout=o.layout, rig=o.rig, ros=o.ros, transport=transport,
                                                           seed=o.seed, supervisor=supervisor))
        actor = o.actor if o.ros is None else dataclasses.replace(o.actor, realtime=True)  # a board cannot wait
        for p, rigs in enumerate(share(o.fleet, o.actors)):
            self.launcher.start("actor", ActorOptions(
                run_id=run, layout=o.layout, actor=actor, rig=o.rig, transport=transport, ros=o.ros,
                name=None if o.actors == 1 else f"rig{p}",  # one process: rig-0 ..., several: rig0-0 ...
                rigs=rigs, init=o.init, run_dir=run_dir, supervisor=supervisor))
        self.launcher.start("actor", ActorOptions(
            run_id=run, layout=o.layout, actor=o.actor, rig=o.rig, transport=transport, init=o.init,
            evaluate=o.eval_episodes, run_dir=run_dir, supervisor=supervisor), name="evaluator")

    def _watch_until_done(self) -> None:
        o = self.o
        last_print = 0.0
        last_rss = -o.rss_every_s
        drill_done_at = None
        while True:
            time.sleep(0.2)
            elapsed = time.time() - self.watch.started
            self.restarts.check()  # RoleFailed when a role is out of restarts
            if elapsed - last_rss >= o.rss_every_s:
                last_rss = elapsed
                self.rss.append({"t_s": round(elapsed, 1), **self.launcher.rss_mb()})
            if self.drill is not None:
                self.drill.tick(self.restarts)
                if self.drill.finished:
                    drill_done_at = drill_done_at or time.monotonic()
                    if time.monotonic() - drill_done_at >= o.settle_s:
                        self.end_reason = f"the drill's {len(self.drill.done)} faults done"
                        break
            with self.watch.lock:
                published = list(self.watch.weights)
                evals = dict(self.watch.evals)
            newest = evals[max(evals)] if evals else None
            if o.increments is not None and increments_done(published, evals, o.increments, elapsed):
                self.end_reason = f"{o.increments} increments"
                break
            if o.until_distance is not None and newest is not None and newest.version > 0 \
                    and newest.distance >= o.until_distance - 1e-9:
                self.end_reason = f"distance {newest.distance:.3f} >= {o.until_distance} at v{newest.version}"
                break
            if elapsed >= o.budget_s:
                self.end_reason = f"time budget of {o.budget_s:.0f} s"
                break
            if self.interrupted:
                self.end_reason = f"interrupted by {self.interrupted}"
                break
            if o.progress and time.monotonic() - last_print >= 2.0:
                last_print = time.monotonic()
                print(self.progress_line(elapsed, newest), file=sys.stderr, flush=True)
        log.info("dagger: ending the run (%s)", self.end_reason)
        print(f"dagger: ending the run ({self.end_reason})", file=sys.stderr, flush=True)

    def progress_line(self, elapsed: float, newest: EvalResult | None) -> str:
        a, lab, lrn = self.watch.latest("actor"), self.watch.latest("labeler"), self.watch.latest("learner")
        ev = f"{newest.distance:.2f} (v{newest.version})" if newest else "-"
        workers = max(1.0, lab.get(m.WORKERS, 1))
        busy, occupied = lab.get(m.BUSY_WORKERS, 0) / workers, lab.get(m.OCCUPIED_WORKERS, 0) / workers
        return (f"[{elapsed:6.0f} s] v{int(a.get(m.POLICY_VERSION, 0))} samples {int(lrn.get(m.DATASET_SIZE, 0))} "
                f"labels/s {lab.get(m.LABELS_PER_S, 0):.0f} (pool busy {busy:.0%}, occupied {occupied:.0%}) eval distance {ev} "
                f"{int(a.get(m.RIGS, 1))} rigs {a.get(m.STATES_PER_S, 0):.0f} st/s, outstanding {int(a.get(m.OUTSTANDING, 0))}, "
                f"expert late {int(a.get(m.EXPERT_LATE, 0))}/{int(a.get(m.EXPERT_STEPS, 0))}, "
                f"dropped {int(a.get(m.DROPPED, 0))}, rejected {int(sum(v.get(m.REJECTED, 0) for v in (a, lab, lrn)))}")

    def _stop_roles(self, bus: Bus, control) -> None:
        for role, timeout in (("actor", 120.0), ("labeler", 120.0), ("learner", 180.0)):
            self.launcher.expect_exit(*(("actor", "evaluator") if role == "actor" else (role,)))
            bus.put(control, Control(command=STOP, role=role, time=time.time()))
            expected = [c for c in self.launcher.children if c.alive
                        and (c.role in (role, "evaluator") if role == "actor" else c.role == role)]
            deadline = time.monotonic() + timeout
            for child in expected:
                if not self.launcher.wait(child, max(0.0, deadline - time.monotonic())):
                    log.warning("dagger: %s did not finish within %.0f s", child.role, timeout)
            time.sleep(0.3)  # the final metrics travel after the process's last word

    # -- results ----------------------------------------------------------------
    def batches_sent(self) -> dict[str, int]:
        """Rig -> the batches it numbered and sent, as its actor last reported (``actor/rig/NAME/batches_sent``)."""
        sent: dict[str, int] = {}
        with self.watch.lock:
            reports = [msg.values for msg in self.watch.metrics.values() if msg.role == "actor"]
        for values in reports:
            for key, value in values.items():
                parts = key.split("/")
                if len(parts) == 4 and parts[:2] == ["actor", "rig"] and parts[3] == "batches_sent":
                    sent[parts[2]] = max(sent.get(parts[2], 0), int(value))
        return sent

    def summary(self) -> RunSummary:
        """What the run came to, once its roles are stopped (the final model and comparison are
        :func:`deploy.run_end.finish`'s)."""
        w = self.watch
        finals = {role: w.latest(role) for role in ("actor", "labeler", "learner", "evaluator")}
        a, lab, lrn = finals["actor"], finals["labeler"], finals["learner"]
        counts = Counts.of(a, lab, lrn, rejected=int(sum(f.get(m.REJECTED, 0) for f in finals.values()) + self._bus.rejected))
        rejected_by_role = {role: int(f.get(m.REJECTED, 0)) for role, f in finals.items()}
        rejected_by_role["dagger"] = self._bus.rejected
        checked = delivery.account(self.run_dir, self.batches_sent())
        actor_killed = any(e.role == "actor" for e in self.restarts.events)
        disagree = reconcile(counts, checked, totals_hold=not actor_killed)
        with w.lock:
            rows = sorted(w.weights, key=lambda r: r["version"])
            evals = dict(sorted(w.evals.items()))
            first = dict(w.at_first_increment)
        increments = []
        for row in rows:
            ev = evals.get(row["version"])
            increments.append(Increment(**row, eval_distance=None if ev is None else round(ev.distance, 4),
                                        eval_success=None if ev is None else round(ev.success_rate, 4)))
        # the versions the (first) actor process drove
        actor_out = next((c.summary() for c in self.launcher.children if c.role == "actor"), None) or {}
        labelled_total = counts.labelled + counts.failed
        busy = lab.get(m.BUSY_S, 0.0)
        return RunSummary(
            run_id=self.keys.run,
            run_dir=str(self.run_dir),
            end=self.end_reason,
            failure=self.failure,
            interrupted=self.interrupted,
            wall_s=round(time.time() - w.started, 1),
            increments=tuple(increments),
            evals={v: Evaluation(samples=e.samples, distance=e.distance, success_rate=e.success_rate)
                   for v, e in evals.items()},
            actor_versions=tuple(actor_out.get("versions", [])),
            counts=counts,
            reconciled=not disagree,
            disagree=tuple(disagree),
            weights_refused=dict(self.weights_refused),
            rejected_by_role=rejected_by_role,
            resubmitted=int(lab.get(m.RESUBMITTED, 0)),
            labels_per_s=round(labelled_total / lab[m.ACTIVE_S], 1) if lab.get(m.ACTIVE_S) else None,
            solver_labels_per_s=round(labelled_total / busy, 1) if busy else None,
            warm_fraction=round(lab.get(m.WARM, 0) / labelled_total, 4) if labelled_total else None,
            warm_solve_ms_median=lab.get(m.WARM_SOLVE_MS + "_median"),
            cold_solve_ms_median=lab.get(m.COLD_SOLVE_MS + "_median"),
            expert_steps=int(a.get(m.EXPERT_STEPS, 0)),
            expert_late=int(a.get(m.EXPERT_LATE, 0)),
            episodes=Episodes(total=int(a.get(m.EPISODES, 0)), goals=int(a.get(m.GOALS, 0)),
                              falls=int(a.get(m.FALLS, 0)), timeouts=int(a.get(m.TIMEOUTS, 0))),
            recipe=self.o.recipe,
            time=WhereTimeGoes.of(a, lab, workers=self.o.labelers, first=first,
                                  train_s=tuple(r["train_s"] for r in rows)),
            delivery=checked,
            restarts=tuple(e.row() for e in self.restarts.events),
            drill=tuple(self.drill.rows(w.started)) if self.drill is not None else None,
            all_recovered=self.drill.all_recovered if self.drill is not None else None,
            rss_mb=tuple(self.rss),
        )


def default_fleet(labelers: int, max_in_flight: int) -> int:
    """Simulated rigs that keep ``labelers`` workers busy: each worker's calls in flight and two more, plus two.

    On the expert's turns each rig waits for one label at a time, so a worker needs a rig for each of its calls in
    flight; the two more a worker are states that wait while its calls run and go together in its next call, since
    every Ray call costs its worker some 1.5-2.9 ms on this project's 2-core machine whatever it carries, and a
    second or third call in flight does not hide it (tools/probe_ray_calls.py). With only the calls' own rigs (the
    earlier default) two labellers were busy 0.875 and 0.894 of the time from the first version, one 0.882 and
    0.883; with two more rigs a worker, 0.908 and 0.906, and 0.917 and 0.903 (docs/results.md, 2026-12-24, fourth
    sitting). The fleet bench's 64 stand-ins reached 0.9 of their capacity with three rigs a stand-in."""
    return labelers * (max_in_flight + 2) + 2


def share(rigs: int, processes: int) -> list[int]:
    """``rigs`` shared out between ``processes`` as evenly as they go (none gets zero)."""
    processes = max(1, min(processes, rigs))
    return [rigs // processes + (p < rigs % processes) for p in range(processes)]


def reconcile(counts: Counts, checked: dict, *, totals_hold: bool = True) -> list[str]:
    """What does not add up in a run's counts (empty: it reconciles), one line each, saying which count.

    The totals span every incarnation of each role (their counters are carried across restarts, the learner's
    stored rows come from its shards, the labeller's from its journal), so they must add up whatever was
    restarted, but for a killed actor: its last second of counts died with it (``totals_hold`` False), and then
    the ledger alone speaks for its batches. The ledger must always hold: every batch a rig numbered stored
    once, every state id once. A batch the actor wrote off (``expired``: unanswered for its label timeout, on a
    machine too loaded for its labellers) is no loss when the ledger holds it: its labels came late, and were
    stored (a run on a loaded machine failed to reconcile on 217 such states, every one of them stored).
    """
    c = counts
    out = []
    if totals_hold:
        settled = c.labelled + c.failed + c.dropped + c.undelivered
        if c.states_sent != settled:
            out.append(f"states_sent {c.states_sent} != labelled {c.labelled} + failed {c.failed} + dropped "
                       f"{c.dropped} + undelivered {c.undelivered} = {settled}")
        if c.stored != c.labelled + c.failed:
            out.append(f"stored {c.stored} != labelled {c.labelled} + failed {c.failed} = {c.labelled + c.failed}")
        if checked["rows_in_shards"] and c.stored != checked["rows_in_shards"]:
            out.append(f"stored {c.stored} != {checked['rows_in_shards']} rows in the shards")
    for name in ("batches_lost", "batches_stored_twice", "states_stored_twice"):
        if checked[name]:
            out.append(f"{name} {checked[name]} (the ledger and the shards, batch by batch)"
                       + (f"; the actor wrote off {c.expired} states as lost in transit" if c.expired else ""))
    return out


def _sum(rows: list[dict]) -> dict:
    out: dict = {}
    for row in rows:
        for k, v in row.items():
            out[k] = out.get(k, 0.0) + v if k in _SUMMED else v
    return out
