"""fmu-manipulation-toolbox's ``fmutool -check`` finds no problem in any of the project's FMUs.

Its checks are an XSD-style conformity check plus semantic checks of the
FMI 2.0 rules; they complement ``fmpy validate`` (which, for example, checks
``ModelStructure/InitialUnknowns``, which ``fmutool`` does not).
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from cosim.build import RECIPES

pytestmark = pytest.mark.slow  # third-party tool

FMUTOOL = Path(sys.executable).with_name("fmutool")


@pytest.mark.parametrize("role", sorted(RECIPES))
def test_fmutool_check_reports_no_problem(fmus, role):
    proc = subprocess.run([str(FMUTOOL), "-input", str(fmus[role]), "-check"], capture_output=True,
                          text=True, timeout=300)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "This FMU seems to be compliant with FMI-2.0." in out
    assert "No semantic error against the FMI-2 standard." in out
    problems = [line for line in out.splitlines() if not line.startswith("INFO")]
    assert problems == [], out
