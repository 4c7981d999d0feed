"""What a finished online run reports: :class:`RunSummary` and its parts, frozen, a doc line under each field.

``labyrinth dagger`` and ``labyrinth drill`` write one of these to RUN_DIR/summary.json (and print it with
``--json``) as :func:`to_json` makes it: ``dataclasses.asdict``, so each JSON key is a field named here.
:class:`deploy.online_run.OnlineRun` builds the run's part (:meth:`OnlineRun.summary`), and
:func:`deploy.run_end.finish` adds the final model and the final comparison.

The parts that other modules own stay their JSON rows: the delivery check (:func:`deploy.delivery.account`),
the restarts (:meth:`deploy.recovery.RestartEvent.row`) and a drill's faults (:meth:`deploy.drill.Fault.row`).
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from common.rig import Outcome
from common.wire import metrics as m

if TYPE_CHECKING:
    from actors.episode import EpisodeResult
    from actors.rig_actor import ActorConfig
    from learner.config import LearnerConfig


@dataclass(frozen=True)
class Recipe:
    """What the network learns from and how, as the roles run it (issue 18's study names each of these)."""

    features: str
    """The network's inputs (``train --features``)."""
    label: str
    """What a label is: the tracked expert's command along its plan, or the plan's first command."""
    beta: float
    """The share of steps the expert drives at first."""
    beta_rounds: int
    """Versions over which beta falls linearly to 0 (0: it decays by ``beta_decay`` instead)."""
    beta_decay: float
    """Beta's factor per version when ``beta_rounds`` is 0."""
    label_every: int
    """Every n-th visited state is labelled."""
    increment: int
    """New labelled samples per retraining."""
    first_epochs: int
    """Epochs of the first training."""
    epochs: int
    """Epochs of each later retraining."""
    min_steps: int
    """Optimiser steps a retraining takes at least."""
    batch_size: int
    """Samples per optimiser step."""
    lr: float
    """Adam's learning rate at the start of each training."""
    lr_schedule: str
    """How the learning rate runs within a training."""

    @classmethod
    def of(cls, actor: ActorConfig, learner: LearnerConfig) -> Recipe:
        """The recipe of a run whose actor and learner are handed these configs (and whose labellers run the
        default expert)."""
        from labeler.config import online

        delay = online().plan_delay_steps
        train = learner.train
        return cls(features=train.features,
                   label=f"tracker along the plan of {delay} steps before" if delay else "the plan's first command",
                   beta=actor.beta, beta_rounds=actor.beta_rounds, beta_decay=actor.beta_decay,
                   label_every=actor.label_every, increment=learner.increment_samples, first_epochs=learner.first_epochs,
                   epochs=learner.epochs, min_steps=learner.min_steps, batch_size=train.batch_size, lr=train.lr,
                   lr_schedule=train.lr_schedule)


@dataclass(frozen=True)
class Counts:
    """The run's totals over every incarnation of each role (:func:`deploy.online_run.reconcile` checks them)."""

    states_sent: int = 0
    """States the actors picked to be labelled (every ``label_every``-th visited: ``actor/states_visited``)."""
    labelled: int = 0
    """States the labeller service labelled."""
    failed: int = 0
    """States the labeller service failed to label (stored all the same, with their solver status)."""
    dropped: int = 0
    """States the actor dropped (counted, never silent)."""
    undelivered: int = 0
    """Labels the labeller dropped because no learner took them at its end."""
    stored: int = 0
    """Labelled pairs the learner stored."""
    rejected: int = 0
    """Malformed payloads refused by any process of the run, this supervisor's included."""
    gaps: int = 0
    """Batch numbers below the highest the labeller received that never came."""
    expired: int = 0
    """States the actor wrote off unanswered (their labels may still have come: ``labels_late``)."""
    labels_late: int = 0
    """Labels that came for states the actor had written off."""
    wanted: int = 0
    """Batch numbers the learner asked for after Zenoh's recovery left them missing (each ask counted)."""
    republished: int = 0
    """Labelled batches the labeller published once more because the learner asked for them."""

    @classmethod
    def of(cls, actor: dict, labeller: dict, learner: dict, *, rejected: int) -> Counts:
        """The totals from the roles' final figures (``role/metric`` -> value)."""
        return cls(states_sent=int(actor.get(m.STATES_VISITED, 0)), labelled=int(labeller.get(m.LABELLED, 0)),
                   failed=int(labeller.get(m.FAILED, 0)), dropped=int(actor.get(m.DROPPED, 0)),
                   undelivered=int(labeller.get(m.UNDELIVERED, 0)), stored=int(learner.get(m.STORED, 0)),
                   rejected=rejected, gaps=int(labeller.get(m.GAPS, 0)), expired=int(actor.get(m.EXPIRED, 0)),
                   labels_late=int(actor.get(m.LABELS_LATE, 0)), wanted=int(learner.get(m.WANTED, 0)),
                   republished=int(labeller.get(m.REPUBLISHED, 0)))


@dataclass(frozen=True)
class Increment:
    """One version the run's learner published, and its held-out evaluation."""

    version: int
    """The version."""
    samples: int
    """Labelled samples it was trained on."""
    wall_s: float
    """Seconds into the run when it was published."""
    train_s: float
    """Seconds its training took."""
    loss: float
    """Its final training loss."""
    eval_distance: float | None = None
    """The evaluator's average distance along the path (None: not evaluated)."""
    eval_success: float | None = None
    """The evaluator's share of episodes at the goal (None: not evaluated)."""


@dataclass(frozen=True)
class Evaluation:
    """One version's held-out evaluation, as the evaluator sent it."""

    samples: int
    """Labelled samples the version was trained on."""
    distance: float
    """Average distance along the path."""
    success_rate: float
    """Share of episodes at the goal."""


@dataclass(frozen=True)
class Episodes:
    """The training episodes the actors drove, by how they ended."""

    total: int = 0
    """Episodes ended."""
    goals: int = 0
    """Of them, at the goal."""
    falls: int = 0
    """Into a hole."""
    timeouts: int = 0
    """Out of time."""


@dataclass(frozen=True)
class RigTime:
    """Where one rig of the fleet spent the run (``actor/rig/NAME/...``)."""

    states_visited: float = 0.0
    """States it visited."""
    wait_s: float = 0.0
    """Seconds it waited for labels."""
    batches_sent: float = 0.0
    """Batches it numbered and sent."""
    states_per_s: float | None = None
    """States over the actor's driving seconds (None: it did not drive)."""
    wait_fraction: float | None = None
    """``wait_s`` over the driving seconds (None: it did not drive)."""


@dataclass(frozen=True)
class PoolTime:
    """How busy the labeller pool was."""

    workers: int
    """Expert workers."""
    busy_fraction: float | None
    """Their busy seconds over their active seconds (None: never active)."""
    busy_fraction_after_first_increment: float | None
    """The same from the first version on (None: no version came, or no activity since)."""
    occupied_fraction: float | None = None
    """Their seconds with a call in flight over their active seconds: the share of the time the pool was given work
    (below 1: it waited for states); above ``busy_fraction`` by each call's cost around its solves (None: never
    active)."""
    occupied_fraction_after_first_increment: float | None = None
    """The same from the first version on."""
    call_fraction: float | None = None
    """The workers' own seconds in calls over their active seconds (decoding, labelling, encoding; read every few
    seconds, so up to that late): between the busy and the occupied fractions, it tells the calls' cost in the
    workers (Python around the solves) from the pool's transport (None: not read)."""


@dataclass(frozen=True)
class LearnerTime:
    """What the learner spent its time on."""

    train_s: tuple[float, ...]
    """Seconds of each increment's training, in order."""


@dataclass(frozen=True)
class WhereTimeGoes:
    """The fleet's rigs (states, waits for labels), the pool (busy fraction) and the learner (time per increment)."""

    rigs: int
    """Rigs that reported."""
    per_rig: dict[str, RigTime]
    """Rig -> where its time went."""
    driving_s: float
    """Seconds the actors drove."""
    label_wait_s: float
    """Seconds the actors' rigs waited for labels, added up."""
    pool: PoolTime
    """The labeller pool."""
    learner: LearnerTime
    """The learner."""

    @classmethod
    def of(cls, actor: dict, labeller: dict, *, workers: int, first: dict, train_s: tuple[float, ...]) -> WhereTimeGoes:
        """From the actor's and the labeller's final figures, the labeller's when the first version came (``first``,
        empty if none came), the pool's size if the labeller never said, and each increment's training time."""
        active = labeller.get(m.ACTIVE_S, 0.0)
        workers = max(1.0, labeller.get(m.WORKERS, workers))

        def share(key: str, since: dict) -> float | None:
            """``key``'s seconds since ``since`` over the active seconds since then and the workers."""
            span = active - since.get(m.ACTIVE_S, 0.0)
            if span <= 0 or key not in labeller:
                return None
            return round((labeller[key] - since.get(key, 0.0)) / (span * workers), 3)

        figures = {rig: {name: round(value, 3) for name, value in f.items()}
                   for rig, f in m.rig_figures(actor, ("states_visited", "wait_s", "batches_sent")).items()}
        driving = actor.get(m.DRIVING_S, 0.0)
        per_rig = {}
        for rig, f in figures.items():
            rates = {"states_per_s": round(f.get("states_visited", 0) / driving, 2),
                     "wait_fraction": round(f.get("wait_s", 0) / driving, 3)} if driving > 0 else {}
            per_rig[rig] = RigTime(**f, **rates)
        return cls(rigs=len(per_rig), per_rig=per_rig, driving_s=round(driving, 1),
                   label_wait_s=round(actor.get(m.LABEL_WAIT_S, 0.0), 1),
                   pool=PoolTime(workers=int(workers), busy_fraction=share(m.BUSY_S, {}),
                                 busy_fraction_after_first_increment=share(m.BUSY_S, first) if first else None,
                                 occupied_fraction=share(m.OCCUPIED_S, {}),
                                 occupied_fraction_after_first_increment=share(m.OCCUPIED_S, first) if first else None,
                                 call_fraction=share(m.CALL_S, {})),
                   learner=LearnerTime(train_s=tuple(train_s)))


@dataclass(frozen=True)
class EpisodeRow(Outcome):
    """One held-out episode of the final comparison: its outcome (common.rig.Outcome: seed, status, steps, time_s,
    last_waypoint, distance) and its mean control time."""

    control_ms_mean: float = 0.0
    """Mean time per control (ms)."""

    @classmethod
    def of(cls, result: EpisodeResult) -> EpisodeRow:
        return cls(**result.to_json(),
                   control_ms_mean=float(np.mean(result.control_ms)) if result.control_ms else 0.0)


@dataclass(frozen=True)
class Score:
    """A controller's figures in the final comparison, rounded as the summary keeps them."""

    distance: float
    """Average distance along the path."""
    success_rate: float
    """Share of episodes at the goal."""
    control_ms: float
    """Mean time per control (ms)."""


@dataclass(frozen=True)
class Entry:
    """One controller's episodes of the final comparison and their :class:`actors.episode.Summary`
    (:func:`deploy.report.entry`)."""

    episodes: tuple[EpisodeRow, ...]
    """Its episodes, seed by seed."""
    distance: float
    """Average distance along the path."""
    success_rate: float
    """Share of episodes at the goal."""
    control_ms: float
    """Mean time per control (ms)."""
    control_ms_p99: float
    """The 99th percentile of the time per control (ms)."""

    @property
    def score(self) -> Score:
        return Score(distance=self.distance, success_rate=self.success_rate, control_ms=self.control_ms)


@dataclass(frozen=True)
class Comparison:
    """The final network against the expert on the same held-out seeds."""

    network: Entry | None
    """The final network (None: the run published no weights)."""
    expert: Entry
    """The expert (the closed-loop MPC, realistic timing)."""


@dataclass(frozen=True)
class RunSummary:
    """Everything a finished run reports: RUN_DIR/summary.json, field by field."""

    run_id: str
    """The run's id (its keys live under labyrinth/RUN_ID/)."""
    run_dir: str
    """Where everything of the run is."""
    end: str
    """Why the run ended, in words (``3 increments``, ``interrupted by SIGTERM``, ``the learner process failed``)."""
    failure: str | None
    """What went wrong when a role failed (None: none did)."""
    interrupted: str | None
    """The signal that asked the run to end early (None: none did)."""
    wall_s: float
    """Seconds the run took, to its roles' end."""
    increments: tuple[Increment, ...]
    """Each version published, in order, with its evaluation."""
    evals: dict[int, Evaluation]
    """Version -> its held-out evaluation."""
    actor_versions: tuple[int, ...]
    """The versions the (first) actor process drove, in order."""
    counts: Counts
    """The run's totals."""
    reconciled: bool
    """The totals and the ledger add up (``disagree`` is empty)."""
    disagree: tuple[str, ...]
    """What does not add up, one line each."""
    weights_refused: dict[str, int]
    """Weights messages not counted as increments, by reason (stale, checksum, model, ledger)."""
    rejected_by_role: dict[str, int]
    """Malformed payloads refused, by role (``dagger``: this supervisor)."""
    resubmitted: int
    """Labeller calls submitted again after a worker was lost."""
    labels_per_s: float | None
    """Labels over the labeller's active seconds."""
    solver_labels_per_s: float | None
    """Labels over the workers' busy seconds."""
    warm_fraction: float | None
    """Share of labels solved from a warm start."""
    warm_solve_ms_median: float | None
    """Median warm-started solve (ms)."""
    cold_solve_ms_median: float | None
    """Median cold solve (ms)."""
    expert_steps: int
    """Steps the expert drove."""
    expert_late: int
    """Of them, steps the network drove because the expert's command was late or no labeller answered."""
    episodes: Episodes
    """The training episodes, by how they ended."""
    recipe: Recipe
    """What the network learned from and how."""
    time: WhereTimeGoes
    """Where the time went."""
    delivery: dict
    """Batch by batch against the learner's ledger (:func:`deploy.delivery.account`)."""
    restarts: tuple[dict, ...]
    """Each role's restart (:meth:`deploy.recovery.RestartEvent.row`)."""
    drill: tuple[dict, ...] | None
    """A drill's faults, one row each (:meth:`deploy.drill.Fault.row`; None: no drill)."""
    all_recovered: bool | None
    """A drill's verdict: every fault asked for was injected and recovered (None: no drill)."""
    rss_mb: tuple[dict[str, float], ...]
    """Resident memory (MB) of each role's process group, sampled: ``t_s`` and role -> MB."""
    final_model: str | None = None
    """RUN_DIR/final.safetensors, a copy of the newest weights (None: the run published none)."""
    comparison_table: str | None = None
    """RUN_DIR/comparison.md, the final comparison in ``labyrinth eval``'s table (None: not run)."""
    final: Score | None = None
    """The final network's score in the comparison (None: not run, or no network)."""
    expert: Score | None = None
    """The expert's score in the comparison (None: not run)."""
    comparison: Comparison | None = None
    """The final comparison, episode by episode (None: not run: asked for none, or the run failed or was
    interrupted)."""

    @property
    def expert_distance(self) -> float | None:
        """The expert's distance in the final comparison, if one ran."""
        return None if self.expert is None else self.expert.distance


def to_json(summary: RunSummary, *, indent: int | None = None) -> str:
    """The summary as summary.json holds it (``--json`` prints it on one line)."""
    # default=str: a value the roles reported in some type JSON lacks must not cost the run its summary
    return json.dumps(dataclasses.asdict(summary), indent=indent, default=str)

