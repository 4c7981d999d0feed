"""Restarting the roles that die, with backoff and a bounded number of tries.

``labyrinth dagger`` asks :meth:`Restarts.check` every tick of its watch loop::

    restarts = Restarts(launcher, RestartPolicy(tries=3), handed=restart_options)
    while running:
        restarts.check()        # a role that died is restarted after its backoff; RoleFailed when out of tries

A role restarts where it stopped, through what it already has: the learner handed ``resume`` (its shards, its
batch ledger and its newest weights), an actor handed ``incarnation`` K (a fresh numbering, so nothing it
sends passes for a repeat) and the weights it asks the learner's queryable for, the labeller service through
the actors' recovering publishers (their caches hold the batches it had in flight). A Zenoh session
reconnects to a restarted router by itself.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RestartPolicy:
    """How often, and how soon, a role that died is started again."""

    tries: int = 3
    """Restarts per role in one run; a role that dies once more ends the run (0: the first death ends it)."""
    backoff_s: float = 1.0
    """Wait before the first restart of a role; each further one waits ``factor`` times longer."""
    factor: float = 2.0
    """Growth of the wait from one restart of a role to the next."""
    max_backoff_s: float = 30.0
    """The longest wait before a restart."""

    def __post_init__(self) -> None:
        if self.tries < 0 or self.backoff_s < 0 or self.factor < 1 or self.max_backoff_s < self.backoff_s:
            raise ValueError(f"restarts: need tries >= 0, backoff_s >= 0, factor >= 1 and max_backoff_s >= backoff_s, "
                             f"got {self}")

    def delay(self, attempt: int) -> float:
        """Seconds to wait before restart number ``attempt`` (1, 2, ...) of one role."""
        return min(self.max_backoff_s, self.backoff_s * self.factor ** (attempt - 1))


class RoleFailed(RuntimeError):
    """A role's process exited with an error and is not restarted (out of tries, or restarts off)."""

    def __init__(self, role: str, message: str):
        super().__init__(message)
        self.role = role


class ChildLike(Protocol):
    """What :class:`Restarts` reads of a launched process (deploy.launch.Child)."""

    role: str
    incarnation: int

    @property
    def alive(self) -> bool: ...

    def log_tail(self, lines: int = 15) -> str: ...


class LauncherLike(Protocol):
    """What :class:`Restarts` needs of a launcher (deploy.launch.Launcher)."""

    def dead(self) -> list: ...

    def restart(self, child, options: Any = None): ...


@dataclass
class Restart:
    """One death of a role, and its restart."""

    role: str
    attempt: int
    exit_code: int | None
    died: float
    """time.time() when the supervisor saw it dead."""
    due: float
    """time.time() when it is to be started again."""
    restarted: float | None = None
    """time.time() when it was started again (None while it waits for its backoff)."""

    def row(self) -> dict:
        return {"role": self.role, "attempt": self.attempt, "exit_code": self.exit_code, "died": round(self.died, 3),
                "restarted": None if self.restarted is None else round(self.restarted, 3),
                "waited_s": None if self.restarted is None else round(self.restarted - self.died, 2)}


@dataclass
class Restarts:
    """Restarts the dead children of a launcher, each after its backoff, each role at most ``policy.tries`` times."""

    launcher: LauncherLike
    policy: RestartPolicy = field(default_factory=RestartPolicy)
    handed: Callable[[ChildLike], Any] = lambda child: None
    """The options a restarted child is handed (its ``incarnation`` one higher, the learner's ``resume``; None: the
    same as before)."""
    clock: Callable[[], float] = time.time
    events: list[Restart] = field(default_factory=list)
    _waiting: dict = field(default_factory=dict)
    """id(child) -> (child, Restart) of the dead children whose restart is due later."""

    def count(self, role: str) -> int:
        """Times ``role`` died so far."""
        return sum(1 for e in self.events if e.role == role)

    def check(self) -> list:
        """Restart what is due; the children started now. RoleFailed when a role died once more than allowed."""
        now = self.clock()
        for child in self.launcher.dead():
            if id(child) in self._waiting:
                continue
            attempt = self.count(child.role) + 1
            code = getattr(getattr(child, "process", None), "returncode", None)
            unasked = " without being asked to stop (a stop from elsewhere, or it lost sight of this supervisor)" \
                if code == 0 else ""
            if attempt > self.policy.tries:
                raise RoleFailed(child.role, f"the {child.role} process exited with status {code}{unasked}"
                                 + (f" after {attempt - 1} restarts" if attempt > 1 else "")
                                 + f":\n{child.log_tail()}\n(full log: {getattr(child, 'log_path', '?')})")
            event = Restart(child.role, attempt, code, died=now, due=now + self.policy.delay(attempt))
            self.events.append(event)
            self._waiting[id(child)] = (child, event)
            log.error("dagger: the %s process exited with status %s%s; restart %d of %d in %.1f s:\n%s", child.role, code,
                      unasked, attempt, self.policy.tries, event.due - now, child.log_tail(5))
        started = []
        for key, (child, event) in list(self._waiting.items()):
            if now >= event.due:
                del self._waiting[key]
                started.append(self.launcher.restart(child, self.handed(child)))
                event.restarted = self.clock()
        return started

    @property
    def waiting(self) -> list[str]:
        """Roles dead and waiting for their restart."""
        return [event.role for _, event in self._waiting.values()]
