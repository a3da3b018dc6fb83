"""An FMU tells when the host already runs a different copy of the project's packages."""
from __future__ import annotations

import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

SCRIPT = textwrap.dedent("""
    import sys
    sys.path.insert(0, {packages!r})
    import fmu_common.variables  # imported first: this copy is the one the FMU will get
    sys.path.insert(1, {root!r})
    from tests.fmi_driver import Driven
    f = Driven({fmu!r}, "plant")
    for status, category, text in f.messages:
        print(status, category, text)
    f.close()
""")


def _instantiate_with(packages: Path, fmu: Path) -> str:
    script = SCRIPT.format(packages=str(packages), root=str(ROOT), fmu=str(fmu))
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_same_sources_give_no_warning(fmus):
    assert "already imported" not in _instantiate_with(ROOT, fmus["plant"])


def test_a_different_imported_copy_is_reported(fmus, tmp_path):
    shutil.copytree(ROOT / "fmu_common", tmp_path / "fmu_common",
                    ignore=shutil.ignore_patterns("__pycache__"))
    with open(tmp_path / "fmu_common" / "variables.py", "a") as f:
        f.write("\n# a local change\n")
    out = _instantiate_with(tmp_path, fmus["plant"])
    assert "warning logStatusWarning package fmu_common is already imported" in out
    assert str(tmp_path / "fmu_common") in out and "sources differ" in out
