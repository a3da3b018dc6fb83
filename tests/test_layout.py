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
