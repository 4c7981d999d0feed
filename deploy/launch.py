"""Starting the roles as separate processes on this machine, and stopping them.

Each child is ``python -m deploy.cli ROLE --settings RUN_DIR/config/NAME.json``:
its whole options value, written to that file, is all it is handed (no other
flag), so it reads its settings as they were built (a restart gets its own
file, ``NAME.K.json``). Its log goes to ``RUN_DIR/logs/NAME.log`` and its last
line of stdout (a JSON summary) is kept for the launcher. Children are ended in a ``finally`` whatever happens:
asked (SIGTERM) first, killed after a grace period. ``RUN_DIR/pids.json``
names the launcher's process and every child's (each child leads its own
process group), so that whoever has to end a run from outside finds them
without searching the process table.
"""
from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from deploy.options import SETTINGS_FLAG, write_settings

log = logging.getLogger(__name__)

PIDS_FILE = "pids.json"
"""In the run directory: the launcher's pid and its children's (see the module's docstring)."""


def recorded_pids(run_dir: Path) -> dict[str, int]:
    """Role -> pid of the children a launcher recorded in ``run_dir`` (empty when it recorded none)."""
    try:
        record = json.loads((Path(run_dir) / PIDS_FILE).read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    return {role: int(entry["pid"]) for role, entry in record.get("children", {}).items()}


@dataclass
class Child:
    """One role process."""

    role: str
    """The child's name in the run (``actor``, ``evaluator``, ...)."""
    command: str
    """The command it runs (``labyrinth COMMAND``: the evaluator is an ``actor``)."""
    options: Any
    """Its whole options value, as handed in its settings file."""
    argv: list[str]
    process: subprocess.Popen
    log_path: Path
    stdout_path: Path
    stem: str = ""
    """Its files' name: RUN_DIR/config/STEM.json, logs/STEM.log (the role, or ROLE-2, ROLE-3 ... for a role's
    further processes, such as a fleet's actors)."""
    started: float = field(default_factory=time.monotonic)
    incarnation: int = 0
    """0 for the first process of this role, then 1, 2, ... for each restart."""

    @property
    def alive(self) -> bool:
        return self.process.poll() is None

    def summary(self) -> dict | None:
        """The JSON object the role printed last, if it printed one."""
        try:
            lines = self.stdout_path.read_text().strip().splitlines()
        except OSError:
            return None
        for line in reversed(lines):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                continue
        return None

    def log_tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


class Launcher:
    """Starts role processes and guarantees they end."""

    def __init__(self, run_dir: Path, *, verbose: int = 0, env: dict | None = None):
        self.run_dir = Path(run_dir)
        self.logs = self.run_dir / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.verbose = verbose
        self.env = dict(os.environ, **(env or {}))
        # a role's local Ray keeps token authentication (deploy/ray_pool.py), whichever Ray it imports first
        self.env.setdefault("RAY_AUTH_MODE", "token")
        self.env["PYTHONUNBUFFERED"] = "1"
        self.children: list[Child] = []
        """The current process of each role started."""
        self.ended: list[Child] = []
        """Processes that a restart replaced."""
        self.expected: set[str] = set()
        """Roles asked to stop: their exit is the end of their work, not a death."""
        self.pids_path = self.run_dir / PIDS_FILE

    def start(self, command: str, options: Any, *, name: str | None = None) -> Child:
        """Start ``labyrinth COMMAND`` handed ``options`` (its whole frozen options value) in its settings file,
        as the child ``name`` (default: the command)."""
        label = name or command
        same = sum(c.role == label for c in self.children)
        child = self._spawn(label, label if not same else f"{label}-{same + 1}", command, options, incarnation=0)
        self.children.append(child)
        self._record_pids()
        return child

    def restart(self, child: Child, options: Any = None) -> Child:
        """Start ``child``'s command again in its place, handed ``options`` (default: the same as before) in a
        settings file of its own; its old process group is killed first (a dead labeller service's Ray processes
        with it). The old log stays, as ``NAME.log``; the new one is ``NAME.K.log``."""
        _signal(child, signal.SIGKILL)
        self.wait(child, 5.0)
        replacement = self._spawn(child.role, child.stem, child.command,
                                  child.options if options is None else options, incarnation=child.incarnation + 1)
        self.children[self.children.index(child)] = replacement
        self.ended.append(child)
        self._record_pids()
        return replacement

    def _spawn(self, label: str, base: str, command: str, options: Any, *, incarnation: int) -> Child:
        stem = base if incarnation == 0 else f"{base}.{incarnation}"
        settings = write_settings(self.run_dir / "config" / f"{stem}.json", command, options,
                                  verbose=max(1, self.verbose))
        argv = [sys.executable, "-m", "deploy.cli", command, SETTINGS_FLAG, str(settings)]
        log_path = self.logs / f"{stem}.log"
        stdout_path = self.logs / f"{stem}.out"
        with open(log_path, "wb") as err, open(stdout_path, "wb") as out:
            process = subprocess.Popen(argv, stdout=out, stderr=err, env=self.env, start_new_session=True)
        log.info("started %s (pid %d%s): %s", label, process.pid,
                 f", restart {incarnation}" if incarnation else "", " ".join(argv[3:]))
        return Child(label, command, options, argv, process, log_path, stdout_path, stem=base, incarnation=incarnation)

    def kill(self, role: str) -> Child:
        """SIGKILL the live process of ``role`` (and its process group), as a fault drill does."""
        child = next((c for c in self.children if c.role == role and c.alive), None)
        if child is None:
            raise LookupError(f"no live {role} process to kill")
        _signal(child, signal.SIGKILL)
        self.wait(child, 5.0)
        return child

    def _record_pids(self) -> None:
        """Write ``pids.json`` anew (atomically): the launcher's pid and each child's pid and role."""
        children = {c.stem: {"pid": c.process.pid, "argv": c.argv[3:]} for c in self.children}  # actor, actor-2, ...
        record = {"launcher": os.getpid(), "children": children}
        tmp = self.pids_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(record, indent=1))
        os.replace(tmp, self.pids_path)

    def expect_exit(self, *roles: str) -> None:
        """The roles are being asked to stop: from now on their exit, with status 0, is no death."""
        self.expected.update(roles)

    def dead(self) -> list[Child]:
        """Children that exited with an error, or at all before they were asked to (a role stopped by something
        else than its supervisor, or one that lost sight of it)."""
        return [c for c in self.children if not c.alive and (c.process.returncode != 0 or c.role not in self.expected)]

    def wait(self, child: Child, timeout: float) -> bool:
        try:
            child.process.wait(timeout=timeout)
            return True
        except subprocess.TimeoutExpired:
            return False

    def rss_mb(self) -> dict[str, float]:
        """Child (its stem: actor, actor-2, ...) -> resident memory (MB) of its process with its descendants (a labeller's Ray processes)."""
        return {c.stem: rss_mb(process_tree(c.process.pid)) for c in self.children if c.alive}

    def stop_all(self, grace_s: float = 10.0) -> None:
        """SIGTERM every live child, then SIGKILL what is left after ``grace_s``."""
        self.expect_exit(*(c.role for c in self.children))
        for child in self.children:
            if child.alive:
                _signal(child, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for child in self.children:
            if child.alive and not self.wait(child, max(0.0, deadline - time.monotonic())):
                log.warning("%s did not stop in %.0f s; killing it", child.role, grace_s)
                _signal(child, signal.SIGKILL)
                self.wait(child, 5.0)


def _signal(child: Child, sig: int) -> None:
    try:
        os.killpg(child.process.pid, sig)  # its own session: Ray's helpers go too
    except (ProcessLookupError, PermissionError):
        pass


def process_tree(root: int) -> list[int]:
    """``root`` and every process descended from it (Ray's workers start their own sessions, so a process group
    misses them; their parents do not)."""
    parents: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            for line in (entry / "status").read_text().splitlines():
                if line.startswith("PPid:"):
                    parents.setdefault(int(line.split()[1]), []).append(int(entry.name))
                    break
        except (OSError, ValueError):
            continue
    tree, todo = [], [root]
    while todo:
        pid = todo.pop()
        tree.append(pid)
        todo.extend(parents.get(pid, ()))
    return tree


def rss_mb(pids: list[int]) -> float:
    """Resident memory of the processes ``pids`` together, MB (those gone meanwhile count 0)."""
    total_kb = 0
    for pid in pids:
        try:
            for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total_kb += int(line.split()[1])
                    break
        except (OSError, ValueError):
            continue
    return round(total_kb / 1024, 1)
