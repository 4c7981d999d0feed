"""The house rule, checked on the source: ``common/`` imports no role, and the roles
(``actors/``, ``labeler/``, ``learner/``) import ``common/`` only, never each other or
``deploy/`` (which wires them together and may import everything)."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROLES = ("actors", "labeler", "learner")
PROJECT = ("common", *ROLES, "deploy")
ALLOWED = {"common": {"common"}, **{role: {"common", role} for role in ROLES}}


def imported_packages(path: Path) -> set[tuple[str, int]]:
    """(top-level project package, line) of every import in the file, function-level ones included."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif isinstance(node, ast.ImportFrom):  # relative: stays in its own package
            names = []
        else:
            continue
        found |= {(name.split(".")[0], node.lineno) for name in names if name.split(".")[0] in PROJECT}
    return found


def violations(package: str) -> list[str]:
    out = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for imported, line in sorted(imported_packages(path)):
            if imported not in ALLOWED[package]:
                out.append(f"{path.relative_to(ROOT)}:{line} imports {imported}")
    return out


@pytest.mark.parametrize("package", ["common", *ROLES])
def test_a_package_imports_only_what_the_layout_allows(package):
    assert violations(package) == []


def test_the_scan_sees_imports_inside_functions(tmp_path):
    module = tmp_path / "m.py"
    module.write_text("import numpy\nfrom common import layout\n\ndef f():\n    from labeler.expert import Expert\n"
                      "    import actors.sim.rig, deploy\n")
    assert imported_packages(module) == {("common", 2), ("labeler", 5), ("actors", 6), ("deploy", 6)}


IO_MODULES = ("common.files.dataset", "common.files.modelfile", "common.files.statefile", "common.files.recording", "common.files.mixture",
              "common.wire.transport", "common.ros.mcap", "common.ros.keys", "deploy.plotting")
"""The ground floor's modules that read or write files or the network."""


@pytest.mark.parametrize("module", ["common.roles", "common.wire.messages", "common.samples", "common.solvers"])
def test_the_ground_floors_value_modules_load_no_io_module(module):
    """Importing a value module alone, in a fresh interpreter, imports none of the I/O modules."""
    import subprocess
    import sys

    code = f"import sys, {module}; print(sorted(m for m in {IO_MODULES!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", f"{module} imports {out.strip()}"


SERVICES = ("actors/rig_actor.py", "actors/held_out.py", "labeler/service.py", "learner/service.py")
"""The roles' services: they take a common.wire.bus.MessageBus and do not know how it travels."""


@pytest.mark.parametrize("path", SERVICES)
def test_a_service_knows_the_bus_interface_not_zenoh(path):
    modules = set()
    for node in ast.walk(ast.parse((ROOT / path).read_text(), path)):
        if isinstance(node, ast.Import):
            modules |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            modules |= {node.module}
    assert "common.wire.bus" in modules
    assert not modules & {"zenoh", "zenoh.ext", "common.wire.transport"}, f"{path} imports {modules & {'zenoh', 'common.wire.transport'}}"


# -- issue 35: each contract in the core, each room holding one thing -------------------------------------------

PACKAGES = ("common", "actors", "labeler", "learner", "deploy")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for package in PACKAGES for p in sorted((ROOT / package).rglob("*.py"))}


def _type_checking_lines(tree: ast.AST) -> set[int]:
    """Lines of the imports under ``if TYPE_CHECKING:`` (for annotations only: no arrow at run time)."""
    lines = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and getattr(node.test, "id", getattr(node.test, "attr", None)) == "TYPE_CHECKING":
            for inner in node.body:
                for sub in ast.walk(inner):
                    if isinstance(sub, (ast.Import, ast.ImportFrom)):
                        lines.add(sub.lineno)
    return lines


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """The project's modules that ``path`` imports at run time (function-level imports included)."""
    tree = ast.parse(path.read_text(), str(path))
    skip = _type_checking_lines(tree)
    found = set()
    for node in ast.walk(tree):
        if getattr(node, "lineno", None) in skip:
            continue
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
        else:
            continue
        found |= {name for name in names if name in modules}
    return found


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(path, modules) - {name} for name, path in modules.items()}


def test_the_rig_contract_lives_in_the_core():
    """Rig, RigStep and the status codes are common/rig.py's; no other module declares them, and every user of a
    rig (episodes, the rig actor, the held-out evaluator) is typed on the protocol, not on a rig of its own."""
    declared = {name for name, path in _modules().items()
                for node in ast.walk(ast.parse(path.read_text()))
                if isinstance(node, ast.ClassDef) and node.name in ("Rig", "RigStep")}
    assert declared == {"common.rig"}
    for path in ("actors/episode.py", "actors/held_out.py", "actors/rig_actor.py"):
        source = (ROOT / path).read_text()
        assert "from common.rig import" in source and "SimRig" not in source, path
    graph = _graph()
    users = [name for name, deps in graph.items() if {"actors.sim.rig", "actors.ros.rig"} & deps
             and not name.startswith(("actors.sim", "actors.ros", "deploy"))]
    assert users == [], f"{users} reach into a rig's implementation"


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_circle():
    assert _cycles(_graph()) == []


def test_the_cycle_finder_finds_a_circle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def _package(module: str) -> str:
    path = ROOT / Path(*module.split("."))
    return module if path.is_dir() else module.rpartition(".")[0]


LAYERS = {
    "deploy": (("deploy.cli",), ("deploy.commands",), ("deploy.bench",), ("deploy",)),
    "actors": (("actors",), ("actors.ros",), ("actors.sim",)),
    "labeler": (("labeler.offline",), ("labeler",)),
}
"""Inside a folder, its layers from the top down; the folders (or modules) of one layer are peers. The command
line is the top, its commands next (``labyrinth bench`` registers the benches), the benches, deploy/'s wiring
below them; the rig's services sit above the physical rig's adapter, which sits
above the simulator (the fake rig is the simulator behind the ROS 2 interface); the offline pipeline above the
labeller's parts."""


def _layer(module: str) -> tuple[int, str] | None:
    """(level, the folder or module of LAYERS) of ``module``: the most specific entry that holds it."""
    top = module.split(".")[0]
    found = None
    for level, peers in enumerate(LAYERS.get(top, ())):
        for entry in peers:
            holds = module == entry or module.startswith(entry + ".")
            if holds and (found is None or len(entry) > len(found[1])):
                found = (level, entry)
    return found


def test_no_arrow_back_up_inside_a_folder():
    """Inside actors/, labeler/ and deploy/ an import goes down the folder's layers (or stays in its own folder),
    never up, nor across to a peer (a bench that imports a command reached up into it)."""
    bad = []
    for name, deps in _graph().items():
        here = _layer(name)
        for dep in deps:
            there = _layer(dep)
            if here is None or there is None or name.split(".")[0] != dep.split(".")[0]:
                continue
            if there[0] < here[0] or (there[0] == here[0] and there[1] != here[1]):
                bad.append(f"{name} imports {dep}")
    assert bad == []


ROOMS = ("common.files", "common.wire", "common.ros")
"""common/'s rooms, above its ground floor (the values every role shares): files on disk, the wire and its
transport, the real rig's ROS 2 interface."""


def test_commons_rooms_import_downwards_only():
    """The ground floor imports no room; a room imports the ground floor and itself, no other room."""
    bad = []
    for name, deps in _graph().items():
        if not name.startswith("common"):
            continue
        room = next((r for r in ROOMS if name == r or name.startswith(r + ".")), None)
        for dep in deps:
            dep_room = next((r for r in ROOMS if dep == r or dep.startswith(r + ".")), None)
            if dep_room is not None and dep_room != room:
                bad.append(f"{name} ({room or 'ground floor'}) imports {dep}")
    assert bad == []


ROLE_COMMANDS = ("learner", "labeler", "actor", "fake-rig", "router")
"""The commands a launcher starts as its children (labyrinth dagger's roles, a bench's router and fake rig)."""


def started_with_flags(path: Path) -> list[str]:
    """Each command line in ``path`` that starts a role's process (``python -m deploy.cli ROLE ...``) with anything
    but its settings file: ``[..., "deploy.cli", COMMAND, SETTINGS_FLAG, FILE]`` and nothing else. A user's
    command (``dagger``, ``run``), which a benchmark or an outsider runs as a user types it, is not a role's."""
    bad = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if not isinstance(node, (ast.List, ast.Tuple)):
            continue
        items = node.elts
        at = next((i for i, e in enumerate(items) if isinstance(e, ast.Constant) and e.value == "deploy.cli"), None)
        if at is None:
            continue
        rest = items[at + 1:]
        first = rest[0] if rest else None
        before = isinstance(first, ast.Starred) or (isinstance(first, ast.Constant) and str(first.value).startswith("-"))
        if isinstance(first, ast.Constant) and not before and first.value not in ROLE_COMMANDS:
            continue  # a user's command
        flag = rest[1] if len(rest) > 1 else None
        handed = (isinstance(flag, ast.Name) and flag.id == "SETTINGS_FLAG") or \
            (isinstance(flag, ast.Constant) and flag.value == "--settings")
        if before or len(rest) != 3 or not handed:
            bad.append(f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path.name}:{node.lineno} "
                       f"{ast.unparse(node)}")
    return bad


def test_no_child_process_is_started_with_a_setting_as_a_flag():
    """A launcher hands each child its whole options in one settings file (deploy/options.py: --settings), never
    as flags turned back into a command line; its Launcher.start takes an options value, not arguments."""
    import inspect

    from deploy.launch import Launcher

    bad = [line for package in PACKAGES for path in sorted((ROOT / package).rglob("*.py"))
           for line in started_with_flags(path)]
    assert bad == []
    kinds = {p.kind for p in inspect.signature(Launcher.start).parameters.values()}
    assert inspect.Parameter.VAR_POSITIONAL not in kinds


def test_the_flag_scan_sees_a_role_started_with_flags(tmp_path):
    module = tmp_path / "m.py"
    module.write_text(
        'import sys\nA = [sys.executable, "-m", "deploy.cli", "learner", "--run-id", "r"]\n'
        'B = [sys.executable, "-m", "deploy.cli", command, SETTINGS_FLAG, str(path), "--threads", "2"]\n'
        'C = [sys.executable, "-m", "deploy.cli", command, SETTINGS_FLAG, str(path)]\n'
        'D = [sys.executable, "-m", "deploy.cli", "dagger", "--layout", "brio"]\n'
        'E = [sys.executable, "-m", "deploy.cli", "-v", command, SETTINGS_FLAG, str(path)]\n'
        'F = [sys.executable, "-m", "deploy.cli", *verbosity, command, SETTINGS_FLAG, str(path)]\n')
    assert [line.split()[0] for line in started_with_flags(module)] == ["m.py:2", "m.py:3", "m.py:6", "m.py:7"]
