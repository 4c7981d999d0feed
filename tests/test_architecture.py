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


IO_MODULES = ("common.dataset", "common.modelfile", "common.statefile", "common.recording", "common.mixture",
              "common.transport", "common.ros_mcap", "common.ros_keys", "deploy.plotting")
"""The ground floor's modules that read or write files or the network."""


@pytest.mark.parametrize("module", ["common.roles", "common.messages", "common.samples", "common.solvers"])
def test_the_ground_floors_value_modules_load_no_io_module(module):
    """Importing a value module alone, in a fresh interpreter, imports none of the I/O modules."""
    import subprocess
    import sys

    code = f"import sys, {module}; print(sorted(m for m in {IO_MODULES!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", f"{module} imports {out.strip()}"


SERVICES = ("actors/rig_actor.py", "actors/held_out.py", "labeler/service.py", "learner/service.py")
"""The roles' services: they take a common.bus.MessageBus and do not know how it travels."""


@pytest.mark.parametrize("path", SERVICES)
def test_a_service_knows_the_bus_interface_not_zenoh(path):
    modules = set()
    for node in ast.walk(ast.parse((ROOT / path).read_text(), path)):
        if isinstance(node, ast.Import):
            modules |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            modules |= {node.module}
    assert "common.bus" in modules
    assert not modules & {"zenoh", "zenoh.ext", "common.transport"}, f"{path} imports {modules & {'zenoh', 'common.transport'}}"
