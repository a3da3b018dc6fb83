"""The FMI Compliance Checker (modelica-tools/FMUComplianceChecker) on every FMI 2.0 FMU.

It checks the modelDescription against the standard and simulates the FMU as a
co-simulation slave (``-k cs``, 10 s at h = 0.01 s) in a process with an empty
environment, logging every call's status.  Its summary must read 0 warnings
and 0 errors of its own.  The controller gets its inputs from a CSV file; the
plant runs open loop (``delta_a = 0``), where the wing rock grows until the
plant refuses a step for leaving its validity bound (a Discard the checker
accepts as a request to stop).  The checker knows FMI 1.0 and 2.0 only; the
FMI 3.0 FMUs are covered by fmusim and FMI Library (``test_native_hosts.py``).
"""
from __future__ import annotations

import math
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from cosim.native_loader import loader_unavailable
from tests import native_hosts
from tests.native_hosts import clean_env, read_csv

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(loader_unavailable() is not None, reason=str(loader_unavailable()))]

H = 0.01
STOP = 10.0


def controller_inputs(path: Path) -> Path:
    """Measurements of a slow oscillation and the command stepping to 1 rad at 2 s."""
    t = np.round(np.arange(0.0, STOP + H / 2, H), 10)
    with open(path, "w") as fh:
        fh.write("time,phi,p,r\n")
        for tk in t:
            fh.write(f"{tk:.2f},{0.1 * math.sin(tk):.9f},{0.1 * math.cos(tk):.9f},{float(tk >= 2.0)}\n")
    return path


def run_checker(fmu: Path, work: Path, inputs: Path | None = None) -> tuple[str, np.ndarray]:
    """The checker's log and its output table."""
    log, out = work / "log.txt", work / "out.csv"
    cmd = [str(native_hosts.fmucheck()), "-k", "cs", "-h", str(H), "-s", str(STOP), "-n", "0",
           "-o", str(out), "-e", str(log), "-t", str(work)]
    if inputs is not None:
        cmd += ["-i", str(inputs)]
    done = subprocess.run([*cmd, str(fmu)], env=clean_env(HOME=str(work)), capture_output=True,
                          text=True, timeout=600)
    text = log.read_text() if log.exists() else ""
    assert done.returncode == 0, f"rc {done.returncode}: {done.stderr[-2000:]}{text[-2000:]}"
    return text, read_csv(out)


def checker_counts(log: str) -> tuple[int, int]:
    """``(warnings, errors)`` the checker itself reported (not the FMU's own messages)."""
    found = re.search(r"Checker reported:\s*(\d+) Warning\(s\)\s*(\d+) Error\(s\)", log)
    assert found, log[-2000:]
    return int(found.group(1)), int(found.group(2))


@pytest.fixture(scope="module")
def checker():
    native_hosts.require_checker()
    return native_hosts.fmucheck()


@pytest.mark.parametrize("role", ["plant", "controller", "command"])
def test_the_compliance_checker_reports_no_warning_and_no_error(checker, fmus, role, tmp_path):
    inputs = controller_inputs(tmp_path / "in.csv") if role == "controller" else None
    log, out = run_checker(fmus[role], tmp_path, inputs)
    warnings, errors = checker_counts(log)
    native_hosts.CHECKER_SUMMARIES.append(
        f"{fmus[role].name}: {warnings} warning(s), {errors} error(s) of the checker; "
        f"simulated to t = {out['time'][-1]:g} s ({len(out)} rows)")
    assert (warnings, errors) == (0, 0), log[-3000:]
    assert "Simulation finished successfully" in log
    if role == "plant":  # open loop: the wing rock leaves its validity bound, the plant stops it
        assert "leaves the model's validity bound" in log and 1.0 < out["time"][-1] < STOP
        assert np.all(np.isfinite(out["phi"])) and abs(out["phi"][-1]) > 1.0
    elif role == "controller":  # u = -Kx x + kr r - u_ad with the inputs it was given
        assert out["time"][-1] == pytest.approx(STOP) and np.all(np.isfinite(out["delta_a"]))
        assert out["e_phi"][-1] != 0.0 and out["W_norm"][-1] > 0.0
    else:  # the paper command: 0 before 20 s
        assert out["time"][-1] == pytest.approx(STOP) and np.all(out["r"] == 0.0)
