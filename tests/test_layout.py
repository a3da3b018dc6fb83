"""The module boundaries the layout promises: no import cycle (not even one held apart by a
function-local import), torch only for network files, fmpy's private API in one module."""
from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _imported_anywhere(path: Path) -> set[str]:
    """Absolute names of every module ``path`` imports, at module level or inside functions."""
    package = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package.rsplit(".", node.level - 1)[0] if node.level else ""
            module = ".".join(p for p in (base, node.module) if p)
            names.add(module)
            names.update(f"{module}.{a.name}" for a in node.names)
    return names


#: The project's packages by layer: a module imports only from its own package or a lower layer.
LAYERS = {"fmu_common": 0, "fmu_plant": 1, "fmu_controller": 1, "fmu_command": 1, "cosim": 2}


def _module_graph() -> dict[str, set[str]]:
    """``{module: project modules it imports}`` over every module of :data:`LAYERS`; importing
    ``a.b.c`` also imports the packages ``a`` and ``a.b``."""
    modules = {}
    for package in LAYERS:
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph = {}
    for name, path in modules.items():
        deps = set()
        for imported in _imported_anywhere(path):
            parts = imported.split(".")
            deps.update(m for m in (".".join(parts[:i]) for i in range(1, len(parts) + 1)) if m in modules)
        graph[name] = deps - {name} - {name.rsplit(".", i)[0] for i in range(1, name.count(".") + 1)}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_cycle_among_the_projects_modules():
    graph = _module_graph()
    assert len(graph) > 50  # the walk found the project
    assert _cycles(graph) == []


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_modules_import_only_their_own_package_and_lower_layers():
    wrong = [f"{a} -> {b}" for a, deps in _module_graph().items() for b in deps
             if a.split(".")[0] != b.split(".")[0] and LAYERS[b.split(".")[0]] >= LAYERS[a.split(".")[0]]]
    assert wrong == []


@pytest.mark.parametrize("path, forbidden", [
    ("cosim/experiments/commands.py", "cosim.cli"),
    ("fmu_controller/training_worker.py", "fmu_controller.training_schedule"),
    ("fmu_controller/network.py", "torch"),
])
def test_a_module_never_imports(path, forbidden):
    assert forbidden not in _imported_anywhere(ROOT / path)


def test_the_deep_learner_runs_without_importing_torch():
    code = ("import sys; from fmu_controller.controller import build_controller; "
            "from fmu_controller.config import ControllerConfig; "
            "c = build_controller(ControllerConfig(mode='sdmrac', hidden_sizes='8', features=4)); "
            "[c.advance(0.1, 0.0, 0.0, 0.01) for _ in range(10)]; c.close(); "
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=120, check=True)
    assert out.stdout.strip() == "False"


def test_only_fmi_direct_uses_fmpys_private_api():
    users = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "cosim").rglob("*.py")
                   if re.search(r"\._functions\b|\.component\b", p.read_text()))
    assert users == ["cosim/fmi_direct.py"]
