"""Fault drills: SIGKILL one part of a running pipeline after another, and time how long the run takes to recover.

:class:`FaultDrill` rides on ``labyrinth dagger``'s watch loop (``DaggerOptions.faults``)::

    drill = FaultDrill(("actor", "labeler", "learner", "router", "ray-worker"), launcher, watch)
    while running:
        restarts.check(); drill.tick(restarts)     # the next fault when due; recovery noticed
    drill.rows()                                   # one row per fault: times, counts, versions

A fault is injected once the first weights are out (so that versions before and after mean something) and each
next one ``gap_s`` after the previous one recovered. A fault has recovered when the killed part is back (the
supervisor restarted the process; Ray restarts its own worker) and the pipeline moves again: a new process of
the role reports, and the learner stores a batch it did not have when the part came back.
"""
from __future__ import annotations

import logging
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from common.wire import metrics as m
from deploy.launch import process_tree

log = logging.getLogger(__name__)

RAY_QUIET_S = 5.0
"""A killed Ray worker with no call in flight leaves nothing to resubmit: after this it counts as back."""
KILLS = ("actor", "labeler", "learner", "router", "ray-worker")
"""What a drill can kill: a role's process (the supervisor restarts it), the router, or one Ray worker."""
ATTACKS = ("forged-weights", "twin-run")
"""What an outsider can do (deploy.attacks): forge the run's weights, start a second dagger of the run's id."""
FAULTS = KILLS + ATTACKS
DEFAULT_FAULTS = KILLS
"""The faults of a drill unless told otherwise."""


@dataclass
class Outsider:
    """What the outsider faults need of the run: its router, its id and board, and the supervisor's own count of
    the weights it refused (the seal's refusals and its own checks)."""

    endpoint: str
    run_id: str
    layout: str
    run_dir: Path
    refused: Callable[[], int]
    forger: object = None
    """The deploy.attacks.Forger, opened when the run's session is (it records the run's first weights)."""


@dataclass
class Fault:
    """One fault injected, and what followed."""

    target: str
    killed: float
    before: dict
    back: float | None = None
    stored_back: float = 0.0
    recovered: float | None = None
    after: dict = field(default_factory=dict)
    known: set = field(default_factory=set)
    error: str | None = None
    twins: dict = field(default_factory=dict)
    """The twin daggers of a twin-run fault (name -> process)."""
    after_note: dict = field(default_factory=dict)

    def row(self, started: float, version_later: int) -> dict:
        rel = (lambda t: None if t is None else round(t - started, 2))
        return {"fault": self.target, "killed_at_s": rel(self.killed), "back_at_s": rel(self.back),
                "recovered_at_s": rel(self.recovered),
                "recover_s": None if self.recovered is None else round(self.recovered - self.killed, 2),
                "before": self.before, "after": self.after, "version_before": self.before["version"],
                "version_later": version_later, "error": self.error}


def ray_workers(root: int) -> list[int]:
    """Pids of the Ray actor processes (``ray::NAME``) under ``root`` (a labeller service's pid); not Ray's own
    agents (killing the dashboard agent takes its raylet down with it), not idle workers."""
    found = []
    for pid in process_tree(root):
        try:
            title = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
        except OSError:
            continue
        if title.startswith("ray::") and not title.endswith("Agent") and title != "ray::IDLE":
            found.append(pid)
    return sorted(found)


class FaultDrill:
    """Injects the faults of a drill one after another into a launcher's processes, and notes their recovery."""

    def __init__(self, faults: tuple[str, ...], launcher, watch, *, gap_s: float = 15.0, first_after_s: float = 5.0,
                 recover_timeout_s: float = 180.0, clock: Callable[[], float] = time.time,
                 outsider: Outsider | None = None):
        unknown = [f for f in faults if f not in FAULTS]
        if unknown:
            raise ValueError(f"drill: unknown fault {unknown[0]!r}; choose from {', '.join(FAULTS)}")
        self.todo = list(faults)
        self.launcher, self.watch, self.clock = launcher, watch, clock
        self.gap_s, self.first_after_s, self.recover_timeout_s = gap_s, first_after_s, recover_timeout_s
        self.done: list[Fault] = []
        self.current: Fault | None = None
        self._next_at: float | None = None
        self.outsider = outsider
        if any(f in ATTACKS for f in faults) and outsider is None:
            raise ValueError(f"drill: {', '.join(f for f in faults if f in ATTACKS)} need the run's router (an outsider)")

    @property
    def finished(self) -> bool:
        """Every fault injected, and recovered or given up on."""
        return not self.todo and self.current is None

    @property
    def all_recovered(self) -> bool:
        """Every fault of the drill injected and recovered (none given up on, none that could not be injected)."""
        return self.finished and bool(self.done) and all(f.recovered is not None for f in self.done)

    def counts(self) -> dict:
        w = self.watch
        actor, lab, lrn = w.latest("actor"), w.latest("labeler"), w.latest("learner")
        with w.lock:
            version = max((r["version"] for r in w.weights), default=0)
        return {"states_sent": int(actor.get(m.STATES_SENT, 0)), "labelled": int(lab.get(m.LABELLED, 0)),
                "stored": int(lrn.get(m.STORED, 0)), "duplicates_suppressed": int(lrn.get(m.DUPLICATES_IGNORED, 0)),
                "resubmitted": int(lab.get(m.RESUBMITTED, 0)),
                "version": version}

    def _processes(self, role: str) -> set[str]:
        return self.watch.processes(role)

    def tick(self, restarts) -> None:
        now = self.clock()
        if self.current is not None:
            self._follow(self.current, restarts, now)
            return
        if not self.todo:
            return
        if self._next_at is None:
            with self.watch.lock:
                published = bool(self.watch.weights)
            if published:
                self._next_at = now + self.first_after_s
            return
        if now >= self._next_at:
            self._inject(self.todo.pop(0), now)

    def _inject(self, target: str, now: float) -> None:
        fault = Fault(target, killed=now, before=self.counts())
        role = "labeler" if target == "ray-worker" else target
        fault.known = self._processes(role)
        try:
            if target in ATTACKS:
                self._attack(fault)
            elif target == "ray-worker":
                labeler = next(c for c in self.launcher.children if c.role == "labeler" and c.alive)
                workers = ray_workers(labeler.process.pid)
                if not workers:
                    raise LookupError("no Ray worker under the labeller service's process")
                os.kill(workers[0], signal.SIGKILL)  # Ray restarts its worker; the dispatcher resubmits its calls
            else:
                self.launcher.kill(target)
        except (LookupError, StopIteration, OSError) as exc:
            fault.error = f"could not kill the {target}: {exc}"
            self.done.append(fault)
            self._next_at = now + self.gap_s
            log.error("drill: %s", fault.error)
            return
        log.warning("drill: %s", "an outsider: " + target if target in ATTACKS else f"killed the {target} (SIGKILL)")
        self.current = fault

    def _attack(self, fault: Fault) -> None:
        """Start an outsider's fault: what it sent, and what the run must show for it, go into ``fault.before``."""
        from deploy import attacks

        o = self.outsider
        fault.before["refused"] = o.refused()
        with self.watch.lock:
            fault.before["increments"] = [r["version"] for r in self.watch.weights]
        if fault.target == "forged-weights":
            fault.before["forged"] = o.forger.forge()
        else:
            fault.twins = attacks.start_twins(o.run_id, o.layout, o.endpoint, o.run_dir)

    def _follow_attack(self, fault: Fault, now: float) -> None:
        """An outsider's fault is over when the run refused all of it; it has recovered when, besides, the run went
        on storing labels and counted no new increment but its own learner's."""
        if fault.back is None:
            if fault.target == "forged-weights":
                sent = sum(fault.before["forged"].values())
                done = self.outsider.refused() - fault.before["refused"] >= sent
            else:
                done = all(p.poll() is not None for p in fault.twins.values())
                if done:
                    for name, proc in fault.twins.items():
                        err = (self.outsider.run_dir / "twins" / f"{name}.txt").read_text(errors="replace").strip()
                        fault.after_note[name] = {"exit": proc.returncode, "said": err.splitlines()[-1] if err else ""}
                        if proc.returncode != 2:
                            fault.error = f"the twin dagger ({name}) was not refused: exit {proc.returncode}: {err[-300:]}"
            if done:
                fault.back = now
                fault.stored_back = self.counts()["stored"]
        if fault.back is not None and fault.error is None and self.counts()["stored"] > fault.stored_back:
            with self.watch.lock:
                versions = [r["version"] for r in self.watch.weights]
            if versions != sorted(set(versions)):
                fault.error = f"the increments are no longer one rising version each: {versions}"
            fault.recovered = now
            fault.after = dict(self.counts(), refused=self.outsider.refused())
            if fault.target == "twin-run":
                fault.after["twins"] = fault.after_note
            log.warning("drill: the run went on through the %s fault (%.1f s)", fault.target, now - fault.killed)

    def _follow(self, fault: Fault, restarts, now: float) -> None:
        role = "labeler" if fault.target == "ray-worker" else fault.target
        if fault.target in ATTACKS:
            self._follow_attack(fault, now)
        elif fault.back is None and fault.target == "ray-worker":
            resubmitted = self.watch.latest("labeler").get(m.RESUBMITTED, 0)
            if resubmitted > fault.before["resubmitted"] or now - fault.killed > RAY_QUIET_S:
                fault.back = now  # the lost calls are submitted again (none were in flight: none to resubmit)
                fault.stored_back = self.counts()["stored"]
        elif fault.back is None:
            restarted = [e for e in restarts.events if e.role == role and e.restarted is not None
                         and e.died >= fault.killed - 1.0]
            if restarted:
                fault.back = restarted[-1].restarted
                fault.stored_back = self.counts()["stored"]
        if fault.back is not None and fault.target not in ATTACKS:
            new_process = fault.target in ("router", "ray-worker") or bool(self._processes(role) - fault.known)
            if new_process and self.counts()["stored"] > fault.stored_back:
                fault.recovered = now
                fault.after = self.counts()
                log.warning("drill: the run recovered from the %s fault in %.1f s", fault.target, now - fault.killed)
        if fault.recovered is None and now - fault.killed > self.recover_timeout_s:
            fault.error = f"not recovered within {self.recover_timeout_s:.0f} s"
            fault.after = self.counts()
            log.error("drill: the %s fault: %s", fault.target, fault.error)
        if fault.error is not None:
            for twin in fault.twins.values():  # a twin that was let in must not go on
                if twin.poll() is None:
                    os.killpg(twin.pid, signal.SIGKILL)
        if fault.recovered is not None or fault.error is not None:
            self.done.append(fault)
            self.current = None
            self._next_at = now + self.gap_s

    def rows(self, started: float) -> list[dict]:
        """One row per fault; ``version_later`` is the newest version when the next fault came (or now)."""
        later = [f.before["version"] for f in self.done[1:]] + [self.counts()["version"]]
        return [f.row(started, v) for f, v in zip(self.done, later)]
