"""The rig actor of online DAgger: drive one rig, or a fleet of them, with the current network; stream what they visit.

::

    actor = RigActor(bus, [rig_a, rig_b], slot, config, reporter, run="r1", name="rig")   # rigs rig-0, rig-1
    actor.start()      # subscribe to each rig's labels, the weights and control
    actor.run()        # episodes until a Control(stop); then drain and report

Each rig of the fleet (a *lane*) is a rig of its own on the wire: its name
(``rig-0``, ``rig-1``, ...; ``NAME-k.K`` after a restart), its state and label
keys, its batch numbers and state ids from 0, its episodes and seeds, its
own draws of the expert's turns. They all drive with the slot's network: new
weights are swapped in once a round, so every rig takes them between two of
its own control steps. One thread runs the lanes in turn, each to its next
wait (cooperatively: a lane is a generator that yields what it waits for),
so that while one rig waits for its expert's label the others drive on, and
a pool of labellers sees as many states at once as there are rigs. A
physical rig (paced by its camera) is a fleet of one.

Each control step of a lane:

1. the network computes the command for the state estimate;
2. with probability ``beta`` (the expert's share, decaying with the policy
   version) the expert drives instead: the state is sent as an urgent batch
   and the lane waits up to ``deadline_ms`` for its label, using the
   network's command when the label is late (counted);
3. otherwise the state joins the lane's outbox, sent in batches of ``batch``
   states of one episode, each with its state id, step, waypoint and policy
   version (every ``label_every``-th step's state: consecutive states at 55
   Hz are nearly the same, so labelling fewer covers more of the board per
   label);
4. flow control: at most ``max_outstanding`` states per rig are sent and not
   yet answered. On the simulated rig the lane waits for answers (nothing is
   dropped, the sim runs as fast as the labellers allow); with ``realtime``
   it holds the control rate and drops the oldest unsent states instead
   (counted). A batch whose labels have not come back within
   ``label_timeout_s`` is written off as lost in transit (counted as
   ``actor/expired``), so that lost messages cannot stall a lane on its
   bound; labels that come later still reach the learner;
5. the rig steps; an episode that ends (goal, fell, timeout) restarts at the start.

What each lane waits for is counted (``actor/rig/NAME/wait_s``, and in all
``actor/label_wait_s``): the run's summary shows where the time goes.
"""
from __future__ import annotations

import itertools
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, Iterator, Sequence

import numpy as np

from actors.policy import NetworkController
from common.wire import metrics as m
from common.files import modelfile
from common import wire
from common.files.dataset import episode_id
from common.heap import release_free_memory
from common.pacing import Pacer
from common.layout import Layout
from common.wire.messages import STOP, Control, LabelledBatch, StateBatch, Weights
from common.files.modelfile import ModelFileError, PolicyWeights
from common.rig import Rig, RigStep
from common.roles import Controller, StepContext
from common.wire.bus import HIGH, NORMAL, MessageBus

log = logging.getLogger(__name__)

ROLE = "actor"
HURRY_DRAIN_S = 3.0
"""The drain after a signal or a lost supervisor: labels still on their way get this long (SIGTERM used to leave
an actor draining for up to its 60 s)."""
INCARNATION_SEEDS = 1_000_000
"""Episode seeds each restart of a rig moves on by: a restarted actor never repeats the dead one's episode ids."""
LANE_SEEDS = 10_000
"""Episode seeds of rig k of a fleet start this many times k later: the rigs never share an episode id."""
REFUSAL_LOG_S = 60.0
"""Refused weights are logged at most this often (each is counted)."""
PACED_DEADLINE_PERIODS = 0.25
"""On a physical rig the expert's turn waits this share of a period: its command, if it comes, still goes out
before the next frame. Waiting a whole period sent every late turn's command a frame late (567 frames missed in
1,876 turns through the fake rig). The expert's plan takes longer than a period there anyway (46 ms on the real
rig): on a board the network drives, as in the method's own DAgger (``--beta 0``)."""


@dataclass(frozen=True)
class ActorConfig:
    """How the rig actor drives, streams and waits."""

    batch: int = 8
    """States per StateBatch (a batch holds consecutive states of one episode)."""
    max_outstanding: int = 64
    """States sent and not yet labelled, at most."""
    realtime: bool = False
    """Hold the rig's control rate (a real rig must); states beyond the bound are dropped, oldest first."""
    beta: float = 0.0
    """The expert's share of the control steps at policy version 0 (0: the method's pure form;
    ``labyrinth dagger`` and ``run`` default to 1, falling over 15 versions)."""
    beta_decay: float = 0.5
    """Factor on beta per policy version: beta(v) = beta * beta_decay ** v (when ``beta_rounds`` is 0)."""
    beta_rounds: int = 0
    """If positive, beta falls linearly to 0 over this many versions instead: beta(v) = beta * (1 - v / beta_rounds)."""
    deadline_ms: float | None = None
    """How long the actor waits for the expert's command on its turns (default: a quarter period on a physical
    rig, whose next frame does not wait; one control period with ``realtime``; on the simulated rig
    ``label_timeout_s``, so that an expert's turn is the expert's command). The expert's command holds until the
    next streamed step."""
    # Why the simulated rig waits the label timeout: beta = 1 with a one-period deadline let the untrained network
    # drive at every step the expert was late, all 702 of 702 on this machine.
    label_every: int = 1
    """Stream every k-th visited state for labelling (1: all of them); the expert's turns fall on these steps."""
    seed: int = 0
    """Seed of the first training episode (episode i uses seed + i), of the expert's turns and of a random first
    network (``labyrinth actor`` without ``--init``)."""
    spread_starts: bool = True
    """In a fleet of K simulated rigs, rig k starts its first episode at rest k/K of the way along the path (every
    later one at the start), so that the fleet's first labels cover the board as one rig's first episode does:
    four rigs all from the start put the first 1,000 labels on the first quarter of brio's path, and their first
    network drove 25 % of it where one rig's drove it all."""
    drain_timeout_s: float = 60.0
    """At stop, how long to wait for the labels of states already sent."""
    label_timeout_s: float = 30.0
    """A batch not answered within this long is written off as lost in transit (counted), freeing its room."""
    resend_after_s: float = 5.0
    """A batch not answered within this long is sent again, the same batch under the same number, and again every
    this long until it is answered or written off (each sending counted as actor/resent). Zenoh's recovery can miss
    what was sent just before a labeller service subscribed (its history query done before the routes to the
    actor's cache were up: 3 batches of 14 in a CI run; tools/probe_zenoh_history.py), and one second sending was
    not enough: one that reached a labeller service which died before labelling it (a drill) was lost. The
    service takes each number once, so a batch that had arrived is not labelled twice."""

    def __post_init__(self) -> None:
        if self.batch < 1 or self.max_outstanding < self.batch:
            raise ValueError(f"actor: need batch >= 1 and max_outstanding >= batch, got {self.batch} and {self.max_outstanding}")
        if self.beta_rounds < 0:
            raise ValueError(f"actor: beta_rounds must be >= 0, got {self.beta_rounds}")
        if self.label_timeout_s <= 0:
            raise ValueError(f"actor: label_timeout_s must be positive, got {self.label_timeout_s}")
        if self.resend_after_s <= 0:
            raise ValueError(f"actor: resend_after_s must be positive, got {self.resend_after_s}")
        if self.label_every < 1:
            raise ValueError(f"actor: label_every must be at least 1, got {self.label_every}")
        if not 0.0 <= self.beta <= 1.0 or not 0.0 <= self.beta_decay <= 1.0:
            raise ValueError(f"actor: beta {self.beta} and beta_decay {self.beta_decay} must lie in [0, 1]")
        if self.seed < 0:
            raise ValueError(f"actor: seed must be >= 0, got {self.seed}")
        if self.deadline_ms is not None and not self.deadline_ms >= 0:
            raise ValueError(f"actor: deadline_ms must be >= 0, got {self.deadline_ms}")
        if self.drain_timeout_s < 0:
            raise ValueError(f"actor: drain_timeout_s must be >= 0, got {self.drain_timeout_s}")

    def beta_at(self, version: int) -> float:
        """The expert's share of the control steps while the network of ``version`` drives."""
        v = max(version, 0)
        if self.beta_rounds > 0:
            return self.beta * max(0.0, 1.0 - v / self.beta_rounds)
        return self.beta * self.beta_decay ** v


class PolicySlot:
    """The network the actor drives with, and the next one, swapped in between two control steps.

    It starts from a network's weights, or from a ready controller (a mixture
    of experts given as ``--init``); every version the learner publishes is
    one network, built with the inference path the first one measured fastest.
    """

    def __init__(self, policy: PolicyWeights | Controller, *, board: str, inference: str = "auto", version: int = 0,
                 layout: Layout | None = None):
        self.board = board
        self.layout = layout
        """The board's layout, for networks that see the path and the holes (``features: path``)."""
        if isinstance(policy, PolicyWeights):
            self.current = NetworkController(policy, layout=layout, inference=inference)
            self.inference = self.current.path.name
            self.version = policy.meta.policy_version
        else:
            self.current = policy
            self.inference = policy.describe().get("inference", inference if inference != "auto" else "numpy-incremental")
            self.version = version
        self._next: tuple[NetworkController, int, float] | None = None
        self.latest_seen = self.version
        self._lock = threading.Lock()
        self.refused = 0
        """Weights refused (checksum, model file, board, architecture)."""
        self._refusal_logged = -REFUSAL_LOG_S

    def offer(self, message: Weights) -> bool:
        """Decode and check new weights (any thread); True if they will be swapped in."""
        if message.version <= self.latest_seen:
            return False
        import hashlib

        if hashlib.sha256(message.model).hexdigest() != message.sha256:
            raise ModelFileError(f"weights v{message.version}: the model bytes do not match their SHA-256")
        policy = modelfile.loads(message.model, source=f"weights v{message.version}", board=self.board)
        controller = NetworkController(policy, layout=self.layout, inference=self.inference)
        with self._lock:
            if message.version > self.latest_seen:
                self.latest_seen = message.version
                self._next = (controller, message.version, message.time)
                return True
        return False

    def take(self, message: Weights, report: m.Reporter, who: str) -> bool:
        """:meth:`offer` for a subscriber: True if the weights will be swapped in; stale ones are counted
        (``actor/weights_stale``), refused ones counted as rejected and logged at most once a minute."""
        try:
            if self.offer(message):
                return True
            report.count(m.WEIGHTS_STALE)
        except ModelFileError as exc:
            self.refused += 1
            report.count(m.REJECTED)
            now = time.monotonic()
            if now - self._refusal_logged >= REFUSAL_LOG_S:
                self._refusal_logged = now
                log.error("%s: refused weights v%d: %s (%d refused so far, logged once a minute)", who,
                          message.version, exc, self.refused)
        return False

    def swap(self) -> tuple[int, float] | None:
        """Swap in the newest offered network, if any: (new version, seconds since it was published)."""
        with self._lock:
            pending, self._next = self._next, None
        if pending is None:
            return None
        self.current, self.version, published = pending
        return self.version, time.time() - published


@dataclass
class _Wait:
    """What a lane waits for: ``ready()`` to hold, or the ``deadline`` (time.monotonic) to pass."""

    ready: Callable[[], bool]
    deadline: float | None = None
    counted: bool = True
    """Whether the time counts as waiting for labels (not a real-time rig's pacing)."""


class Lane:
    """One rig of a fleet: its name on the wire, its episodes and batch numbers, what it has sent."""

    def __init__(self, actor: "RigActor", rig: Rig, name: str, index: int):
        c, bus = actor.config, actor.bus
        self.rig, self.name, self.index = rig, name, index
        self.seeds = itertools.count(c.seed + INCARNATION_SEEDS * actor.incarnation + LANE_SEEDS * index)
        self.rng = np.random.default_rng(c.seed + INCARNATION_SEEDS * actor.incarnation + 7919 + LANE_SEEDS * index)
        self.seq = itertools.count()
        self.state_ids = itertools.count()
        self.outbox: deque = deque()
        self.pending: dict[int, tuple[int, float]] = {}
        """Batches sent and neither answered nor written off: seq -> (states, monotonic time sent)."""
        self.unsent_again: dict[int, list] = {}
        """The same batches, to send again: seq -> [the batch, urgent, monotonic time last sent]."""
        self.urgent: dict[int, LabelledBatch] = {}
        self.episodes = 0
        # Recovering publishers: a labeller service that joins late, restarts, or misses a batch, fetches it from
        # their cache. Batches sent and unanswered are at most max_outstanding (one state each, at the least), and
        # the newest ones: a cache that size holds them, and a restarted service labels no more than that again
        # (with 256 it labelled up to 256 answered batches first, and an unanswered one waited past label_timeout_s).
        cache = max(16, c.max_outstanding)
        self.states = bus.publisher(bus.keys.states(name), priority=NORMAL, recover=True, cache=cache)
        self.urgent_states = bus.publisher(bus.keys.states(name), priority=HIGH, recover=True, cache=cache)
        self.metric = lambda what: m.rig_metric(name, what)

    @property
    def outstanding(self) -> int:
        return sum(n for n, _ in self.pending.values())


class RigActor:
    """Drives a fleet of single-ball rigs with the slot's network and streams the states they visit."""

    def __init__(self, bus: MessageBus, rig: Rig | Sequence[Rig], slot: PolicySlot, config: ActorConfig,
                 reporter: m.Reporter, *, run: str, name: str, incarnation: int = 0):
        rigs = list(rig) if isinstance(rig, (list, tuple)) else [rig]
        if not rigs or any(r.n != 1 for r in rigs):
            raise ValueError("actor: drives single-ball rigs; build each rig with one ball (n=1)")
        if len(rigs) > 1 and any(r.paced for r in rigs):
            raise ValueError("actor: a physical rig is a fleet of one: run one actor for it")
        self.bus, self.slot, self.config, self.report = bus, slot, config, reporter
        self.run_id, self.name, self.incarnation = run, name, incarnation
        self.stopping = threading.Event()
        self.versions: list[int] = [slot.version]
        """Policy versions driven, in the order they were swapped in."""
        self._answered = threading.Condition()
        self._warned_alone = False
        self._drain_s = config.drain_timeout_s
        self.lanes = [Lane(self, r, lane_name(name, k, len(rigs), incarnation), k) for k, r in enumerate(rigs)]
        self._by_name = {lane.name: lane for lane in self.lanes}
        first = rigs[0]
        self.period = first.dt
        if config.deadline_ms is not None:
            self.deadline_s = config.deadline_ms / 1e3
        elif first.paced:  # a board's camera does not wait: a quarter period, so that the command still beats the next frame
            self.deadline_s = PACED_DEADLINE_PERIODS * self.period
        else:  # the simulated rig in real time waits a period; otherwise for the expert (sim time stands still)
            self.deadline_s = self.period if config.realtime else config.label_timeout_s
        reporter.rate(m.STATES_PER_S, m.STATES_VISITED)
        for lane in self.lanes:
            reporter.rate(lane.metric("states_per_s"), lane.metric("states_visited"))
            reporter.rate(lane.metric("wait_fraction"), lane.metric("wait_s"))  # seconds waited a second
        reporter.gauge(m.RIGS, len(self.lanes))
        self._started: float | None = None
        reporter.extra = self._figures

    def _figures(self) -> dict:
        out = {m.POLICY_LAG_VERSIONS: self.slot.latest_seen - self.slot.version, m.POLICY_VERSION: self.slot.version}
        if self._started is not None:
            out[m.DRIVING_S] = time.monotonic() - self._started
        return out

    @property
    def rig(self) -> Rig:
        """The rig of a fleet of one."""
        return self.lanes[0].rig

    # -- subscriptions (Zenoh's thread) ----------------------------------------
    def start(self) -> None:
        keys = self.bus.keys
        for lane in self.lanes:
            self.bus.subscribe(keys.labels(lane.name), wire.Decoder(LabelledBatch, where="actor labels"),
                               self._on_labels, recover=True)
        self.bus.subscribe(keys.weights, wire.Decoder(Weights, where="actor weights"), self._on_weights)
        self.bus.subscribe(keys.control, wire.Decoder(Control, where="actor control"), self._on_control)
        latest = self.bus.query(keys.weights_latest, wire.Decoder(Weights, where="actor weights query"), timeout_s=2.0)
        if latest is not None:
            self._on_weights(latest)

    def _on_labels(self, labels: LabelledBatch) -> None:
        lane = self._by_name.get(labels.rig)
        if lane is None:  # sealed by the run, on this lane's key, but naming another rig: not this one's
            self.report.count(m.REJECTED)
            return
        with self._answered:
            lane.unsent_again.pop(labels.seq, None)
            if lane.pending.pop(labels.seq, None) is None:  # written off before it came, or a repeat: the learner has it
                self.report.count(m.LABELS_LATE, len(labels.states))
            if labels.urgent:
                lane.urgent[labels.seq] = labels
            self._answered.notify_all()
        self.report.count(m.LABELS_RECEIVED, len(labels.states))

    def _on_weights(self, message: Weights) -> None:
        if self.slot.take(message, self.report, f"actor {self.name}"):
            log.info("actor %s: weights v%d ready to swap in", self.name, message.version)

    def _on_control(self, message: Control) -> None:
        if message.command == STOP and message.role in ("*", ROLE):
            self.stop()

    # -- the loop ---------------------------------------------------------------
    @property
    def outstanding(self) -> int:
        """States sent and neither answered nor written off, over every rig."""
        with self._answered:
            return sum(lane.outstanding for lane in self.lanes)

    def _expire(self, lane: Lane) -> None:
        """Write off the lane's batches older than ``label_timeout_s`` (call with ``_answered`` held)."""
        cutoff = time.monotonic() - self.config.label_timeout_s
        old = [seq for seq, (_, sent) in lane.pending.items() if sent < cutoff]
        for seq in old:
            self.report.count(m.EXPIRED, lane.pending.pop(seq)[0])
            lane.unsent_again.pop(seq, None)
        if old:
            log.warning("actor %s: %d batches unanswered after %.0f s, written off as lost in transit "
                        "(counted as %s; the labeller counts lost state batches as gaps)",
                        lane.name, len(old), self.config.label_timeout_s, m.EXPIRED)

    def _resend(self, lane: Lane) -> None:
        """Send again the lane's batches unanswered for ``resend_after_s`` since they were last sent (every
        ``resend_after_s`` until answered or written off)."""
        now = time.monotonic()
        cutoff = now - self.config.resend_after_s
        with self._answered:
            again = [entry for entry in lane.unsent_again.values() if entry[2] < cutoff]
            for entry in again:
                entry[2] = now
        for batch, urgent, _ in again:
            self.bus.put(lane.urgent_states if urgent else lane.states, batch)
        if again:
            self.report.count(m.RESENT, len(again))
            log.debug("actor %s: sent %d unanswered batches again", lane.name, len(again))

    def _room(self, lane: Lane) -> int:
        """States the lane may still send under the bound, once lost batches are written off."""
        self._resend(lane)
        with self._answered:
            self._expire(lane)
            return self.config.max_outstanding - lane.outstanding

    def run(self, *, max_episodes: int | None = None) -> dict:
        """Episodes on every rig until stopped (or ``max_episodes`` each); then send what is left, wait for its
        labels, report."""
        self._started = time.monotonic()
        runners = {lane.name: self._lane(lane, max_episodes) for lane in self.lanes}
        waits: dict[str, _Wait | None] = dict.fromkeys(runners)
        since: dict[str, float] = {}
        while runners:
            self._swap()
            progressed = False
            for name, runner in list(runners.items()):
                wait = waits[name]
                if wait is not None and not (wait.ready() or (wait.deadline is not None and time.monotonic() >= wait.deadline)):
                    continue
                if wait is not None and wait.counted:
                    self._count_wait(self._by_name[name], time.monotonic() - since.pop(name))
                try:
                    waits[name] = next(runner)
                except StopIteration:
                    del runners[name]
                    continue
                progressed = True
                if waits[name] is not None:
                    since[name] = time.monotonic()
            if not progressed:
                self._idle([w for n, w in waits.items() if n in runners and w is not None])
        self._drain()
        return self.report.snapshot()

    def _count_wait(self, lane: Lane, waited_s: float) -> None:
        self.report.count(m.LABEL_WAIT_S, waited_s)
        self.report.count(lane.metric("wait_s"), waited_s)

    def _idle(self, waits: list[_Wait]) -> None:
        """Every lane waits: sleep until a label comes (it notifies) or the nearest deadline."""
        deadlines = [w.deadline for w in waits if w.deadline is not None]
        timeout = max(0.0, min(deadlines) - time.monotonic()) if deadlines else 1.0
        with self._answered:
            if not any(w.ready() for w in waits):
                self._answered.wait(timeout=min(timeout, 1.0))

    def _lane(self, lane: Lane, max_episodes: int | None) -> Iterator[_Wait | None]:
        while not self.stopping.is_set() and (max_episodes is None or lane.episodes < max_episodes):
            yield from self._episode(lane, next(lane.seeds), start=self._first_start(lane))
            lane.episodes += 1
            if not self.stopping.is_set() and lane.index == 0:
                release_free_memory()  # between episodes: never inside a control step

    def _first_start(self, lane: Lane) -> np.ndarray | None:
        """Where rig k of a fleet of K starts its first episode (k/K along the path; see ``spread_starts``), or None
        (the start)."""
        k, n = lane.index, len(self.lanes)
        if not self.config.spread_starts or lane.episodes or k == 0 or lane.rig.paced \
                or not hasattr(lane.rig, "start_progress_at"):
            return None
        from common.geometry import BoardGeometry

        geometry = BoardGeometry(lane.rig.layout)
        return geometry.point_at(np.array([geometry.length * k / n]))

    def _episode(self, lane: Lane, seed: int, start: np.ndarray | None = None) -> Iterator[_Wait | None]:
        rig, report, c = lane.rig, self.report, self.config
        episode = episode_id(self.run_id, seed)
        if start is None:
            obs = rig.reset(seed)
        else:
            obs = rig.reset(seed, positions=start)
            rig.start_progress_at(start)
            obs = RigStep(obs.estimate, rig.waypoint, obs.codes, obs.step)
        self.slot.current.reset(seed)
        pacer = Pacer(self.period) if c.realtime and not rig.paced else None  # a physical rig's step waits for its camera
        expert_command = None
        while obs.running[0] and not self.stopping.is_set():
            controller = self.slot.current
            state = obs.estimate[0]
            context = StepContext(step=obs.step, waypoint=int(obs.waypoint[0]), episode=episode)
            t0 = time.perf_counter()
            command = controller.act(state, context)
            report.sample(m.CONTROL_MS, (time.perf_counter() - t0) * 1e3)
            if obs.step % c.label_every == 0:
                expert_command = None
                report.count(m.STATES_VISITED)
                report.count(lane.metric("states_visited"))
                row = (next(lane.state_ids), obs.step, int(obs.waypoint[0]), state.astype(np.float32))
                if lane.rng.uniform() < c.beta_at(self.slot.version):
                    command = expert_command = yield from self._expert_turn(lane, episode, row, command)
                else:
                    lane.outbox.append(row)
                    if len(lane.outbox) >= c.batch:
                        yield from self._send_outbox(lane, episode)
            elif expert_command is not None:
                command = expert_command  # the expert's turn lasts until the next streamed step
            if pacer is not None:
                due = pacer.next()
                if due is not None:
                    yield _Wait(lambda: False, due, counted=False)
            obs = rig.step(command)
            yield None  # one step done: the other rigs' turn
        yield from self._send_outbox(lane, episode, flush=True)
        status = str(obs.status[0])
        if status != "running":
            report.count(m.EPISODES)
            report.count({"goal": m.GOALS, "fell": m.FALLS, "timeout": m.TIMEOUTS}[status])

    def _swap(self) -> None:
        swapped = self.slot.swap()
        if swapped is None:
            return
        version, lag_s = swapped
        self.versions.append(version)
        self.report.count(m.SWAPS)
        self.report.gauge(m.POLICY_VERSION, version)
        self.report.gauge(m.POLICY_LAG_S, lag_s)
        self.report.gauge(m.BETA, self.config.beta_at(version))
        self.slot.current.reset(0)

    def _expert_turn(self, lane: Lane, episode: int, row: tuple,
                     network_command: np.ndarray) -> Iterator[_Wait | None]:
        """Send one state as urgent and wait up to the deadline for the expert's command (the generator's value).

        On the simulated rig (not ``realtime``) the lane first waits until every state it has already sent is
        answered, so that the expert's answer is not queued behind them: the deadline then measures the expert
        alone. A real rig cannot wait; there the urgent state jumps the queue of its worker.
        """
        yield from self._send_outbox(lane, episode, flush=True)  # keep the episode's states in order for warm starts
        if not self.config.realtime:
            yield from self._wait_for_room(lane, self.config.max_outstanding)
        elif self._room(lane) < 1:
            self.report.count(m.EXPERT_STEPS)
            self.report.count(m.EXPERT_LATE)
            lane.outbox.append(row)
            return network_command
        seq = self._send(lane, [row], episode, urgent=True)
        self.report.count(m.EXPERT_STEPS)
        if seq < 0:  # no labeller to ask
            self.report.count(m.EXPERT_LATE)
            return network_command
        deadline = time.monotonic() + self.deadline_s
        if self.deadline_s > 0:
            if lane.rig.paced:  # a physical rig's loop does not leave its one lane: wait here, briefly
                t0 = time.monotonic()
                with self._answered:
                    while seq not in lane.urgent and not self.stopping.is_set() and time.monotonic() < deadline:
                        self._answered.wait(max(0.0, deadline - time.monotonic()))
                self._count_wait(lane, time.monotonic() - t0)
            else:
                answered = lambda: seq in lane.urgent or self.stopping.is_set()  # noqa: E731
                while not answered() and time.monotonic() < deadline:  # sent again every resend_after_s meanwhile
                    yield _Wait(answered, min(deadline, time.monotonic() + self.config.resend_after_s))
                    if not answered():
                        self._resend(lane)
        with self._answered:
            labels = lane.urgent.pop(seq, None)
            lane.urgent.clear()  # answers that came after their turn ended are of no use now
        if labels is None:
            self.report.count(m.EXPERT_LATE)
            return network_command
        commands = labels.commands[0]
        return commands.astype(np.float64) if np.all(np.isfinite(commands)) else network_command

    def _send_outbox(self, lane: Lane, episode: int, flush: bool = False) -> Iterator[_Wait | None]:
        """Send full batches (and with ``flush`` the rest) as the outstanding bound allows."""
        cfg = self.config
        while lane.outbox and (flush or len(lane.outbox) >= cfg.batch):
            rows = [lane.outbox.popleft() for _ in range(min(cfg.batch, len(lane.outbox)))]
            if cfg.realtime:
                room = self._room(lane)
                if room < len(rows):
                    lane.outbox.extendleft(reversed(rows))
                    # The oldest go first; at an episode's end nothing of it may wait for the next.
                    self._drop_oldest(lane, len(lane.outbox) if flush else len(lane.outbox) - max(room, 0))
                    return
            else:
                yield from self._wait_for_room(lane, len(rows))
            self._send(lane, rows, episode, urgent=False)

    def _drop_oldest(self, lane: Lane, n: int) -> None:
        for _ in range(min(n, len(lane.outbox))):
            lane.outbox.popleft()
            self.report.count(m.DROPPED)

    def _wait_for_room(self, lane: Lane, n: int) -> Iterator[_Wait | None]:
        def room() -> bool:
            self._resend(lane)
            with self._answered:
                self._expire(lane)
                return lane.outstanding + n <= self.config.max_outstanding or self.stopping.is_set()

        if room():
            return
        if lane.rig.paced:  # a fleet of one physical rig: wait here
            t0 = time.monotonic()
            with self._answered:
                while not room():
                    self._answered.wait(timeout=min(1.0, self.config.label_timeout_s))
            self._count_wait(lane, time.monotonic() - t0)
            return
        every = min(self.config.label_timeout_s, self.config.resend_after_s)  # room() resends, then writes off
        yield _Wait(room, time.monotonic() + every)
        while not room():  # the write-off frees its room at the timeout
            yield _Wait(room, time.monotonic() + every)

    def _send(self, lane: Lane, rows: list, episode: int, *, urgent: bool) -> int:
        publisher = lane.urgent_states if urgent else lane.states
        if self.config.realtime and not publisher.matching_status.matching:
            # A rig cannot wait for the labellers to come: its states go uncollected (counted), the loop on.
            self.report.count(m.DROPPED, len(rows))
            if not self._warned_alone:
                self._warned_alone = True
                log.warning("actor %s: no labeller service listens; states are dropped (counted in %s) until one does",
                            lane.name, m.DROPPED)
            return -1
        seq = next(lane.seq)  # numbered only when sent: the labeller counts a missing number as lost
        ids, steps, waypoints, states = zip(*rows)
        batch = StateBatch(
            rig=lane.name, seq=seq, state_ids=np.asarray(ids, np.int64), episode=episode,
            steps=np.asarray(steps, np.int32), waypoints=np.asarray(waypoints, np.int32),
            states=np.stack(states).astype(np.float32), policy_version=self.slot.version, time=time.time(), urgent=urgent,
        )
        self.bus.wait_for_subscribers(publisher, self.stopping, what="the labeller service")
        with self._answered:
            lane.pending[seq] = (len(rows), time.monotonic())
            lane.unsent_again[seq] = [batch, urgent, time.monotonic()]
        self.bus.put(publisher, batch)
        self.report.count(m.STATES_SENT, len(rows))
        self.report.gauge(lane.metric("batches_sent"), seq + 1)
        self.report.gauge(m.OUTSTANDING, self.outstanding)
        return seq

    def stop(self, *, hurry: bool = False) -> None:
        """End the run after the current step; the states sent get their labels for ``drain_timeout_s``, or with
        ``hurry`` (a signal, a supervisor gone) for at most HURRY_DRAIN_S."""
        if hurry:
            self._drain_s = min(self._drain_s, HURRY_DRAIN_S)
        self.stopping.set()
        with self._answered:
            self._answered.notify_all()

    def _drain(self) -> None:
        deadline = time.monotonic() + self._drain_s
        with self._answered:
            for lane in self.lanes:
                self._expire(lane)
            while self.outstanding > 0 and time.monotonic() < deadline:
                self._answered.wait(timeout=min(0.5, self.config.resend_after_s))
                for lane in self.lanes:
                    self._resend(lane)  # the last batches get their second sending too
                    self._expire(lane)  # a lost batch among the last ones costs label_timeout_s, not the whole drain
        if self.outstanding:
            log.warning("actor %s: %d states sent were not labelled within %.0f s", self.name, self.outstanding,
                        self.config.drain_timeout_s)
        self.report.gauge(m.OUTSTANDING, self.outstanding)


def lane_name(name: str, index: int, rigs: int, incarnation: int) -> str:
    """The wire name of rig ``index`` of a fleet of ``rigs`` called ``name``: ``name`` itself for a fleet of one
    (``rig-0``), else ``name-index``; ``.K`` after its K-th restart."""
    base = name if rigs == 1 else f"{name}-{index}"
    return f"{base}.{incarnation}" if incarnation else base


def initial_policy(board: str, *, half_extent: np.ndarray, tilt_max: np.ndarray, seed: int) -> PolicyWeights:
    """The randomly initialised network the method starts from (policy version 0).

    Its input normalisation is the board's scale (positions by the half extent,
    speeds by 0.1 m/s, tilts by their limits), so that random weights give
    commands of a sensible size everywhere on the board.
    """
    std = np.concatenate([half_extent, [0.1, 0.1], tilt_max]).astype(np.float32)
    meta = modelfile.ModelMeta(board=board, dataset_size=0, policy_version=0, training={"init": "random", "seed": seed})
    return modelfile.random_policy(modelfile.Architecture(), np.zeros(6, np.float32), std, meta,
                                   np.random.default_rng(seed))

