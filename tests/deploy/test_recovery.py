"""The supervisor's restarts, on a stub launcher: a role that dies is started again after its backoff, with what it
needs to go on; one that keeps dying ends the run with its log."""
from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from deploy.recovery import RestartPolicy, Restarts, RoleFailed


@dataclass
class StubProcess:
    returncode: int | None = None


@dataclass
class StubChild:
    role: str
    incarnation: int = 0
    options: dict = field(default_factory=dict)
    process: StubProcess = field(default_factory=StubProcess)

    @property
    def alive(self) -> bool:
        return self.process.returncode is None

    def log_tail(self, lines: int = 15) -> str:
        return f"{self.role} log tail"


class StubLauncher:
    """The launcher's dead() and restart(), without processes."""

    def __init__(self, *roles: str):
        self.children = [StubChild(r) for r in roles]
        self.restarted: list[tuple[str, int, tuple]] = []

    def die(self, role: str, code: int = -9) -> None:
        next(c for c in self.children if c.role == role).process.returncode = code

    def dead(self) -> list:
        return [c for c in self.children if not c.alive and c.process.returncode != 0]

    def restart(self, child, options=None):
        new = StubChild(child.role, child.incarnation + 1, child.options if options is None else options)
        self.children[self.children.index(child)] = new
        self.restarted.append((child.role, new.incarnation, new.options))
        return new


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def _restarts(launcher, clock, **policy) -> Restarts:
    handed = lambda child: {"incarnation": child.incarnation + 1} if child.role == "actor" else None  # noqa: E731
    return Restarts(launcher, RestartPolicy(**policy), handed=handed, clock=clock)


def test_a_dead_role_is_restarted_after_its_backoff_with_the_options_it_goes_on_with():
    launcher, clock = StubLauncher("learner", "actor"), Clock()
    restarts = _restarts(launcher, clock, tries=3, backoff_s=2.0)
    launcher.die("actor")
    assert restarts.check() == [] and restarts.waiting == ["actor"]  # seen dead, waiting out its backoff
    clock.now += 1.9
    assert restarts.check() == []
    clock.now += 0.2
    started = restarts.check()
    assert [c.role for c in started] == ["actor"] and launcher.restarted == [("actor", 1, {"incarnation": 1})]
    assert restarts.waiting == [] and restarts.events[0].row()["waited_s"] == pytest.approx(2.1)
    assert restarts.check() == []  # the new one lives: nothing more to do


def test_the_backoff_grows_and_a_role_out_of_tries_ends_the_run():
    launcher, clock = StubLauncher("labeler"), Clock()
    restarts = _restarts(launcher, clock, tries=2, backoff_s=1.0, factor=3.0)
    waits = []
    for _ in range(2):
        launcher.die("labeler", code=1)
        restarts.check()
        due = restarts.events[-1].due - clock.now
        waits.append(due)
        clock.now += due
        assert len(restarts.check()) == 1
    assert waits == [1.0, 3.0]
    launcher.die("labeler", code=1)
    with pytest.raises(RoleFailed, match="labeler process exited with status 1 after 2 restarts") as err:
        restarts.check()
    assert err.value.role == "labeler" and "labeler log tail" in str(err.value)


def test_restarts_off_the_first_death_ends_the_run():
    launcher, clock = StubLauncher("learner"), Clock()
    restarts = _restarts(launcher, clock, tries=0)
    launcher.die("learner", code=2)
    with pytest.raises(RoleFailed, match="status 2"):
        restarts.check()


def test_a_role_that_ended_normally_is_not_restarted():
    launcher, clock = StubLauncher("actor"), Clock()
    restarts = _restarts(launcher, clock)
    launcher.die("actor", code=0)
    clock.now += 100
    assert restarts.check() == [] and restarts.events == []


def test_the_policy_refuses_what_cannot_work():
    with pytest.raises(ValueError, match="tries >= 0"):
        RestartPolicy(tries=-1)
    assert RestartPolicy(backoff_s=1, factor=2, max_backoff_s=5).delay(10) == 5
