"""``examples/fmpy_closed_loop.py``, a user's own fmpy script, reproduces our master bit for bit."""
from __future__ import annotations

import ast
import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.system import closed_loop
from fmu_common.scenarios import get_scenario

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "fmpy_closed_loop.py"
PROJECT_PACKAGES = {"cosim", "fmu_common", "fmu_plant", "fmu_controller", "fmu_command", "tests"}


def test_example_imports_nothing_from_the_project():
    tree = ast.parse(EXAMPLE.read_text())
    imported = {alias.name.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.Import)
                for alias in node.names}
    imported |= {node.module.split(".")[0] for node in ast.walk(tree)
                 if isinstance(node, ast.ImportFrom) and node.module}
    assert imported & PROJECT_PACKAGES == set()
    assert "fmpy" in imported


def test_example_script_matches_our_gauss_seidel_master(fmus, tmp_path):
    out = tmp_path / "loop.csv"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # only fmpy and the FMUs
    proc = subprocess.run([sys.executable, str(EXAMPLE), str(fmus["plant"]), str(fmus["controller"]),
                           "--mode", "mrac", "--step", "0.01", "--stop-time", "30", "--out", str(out)],
                          capture_output=True, text=True, cwd=tmp_path, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "3001 points" in proc.stdout and "rms tracking error" in proc.stdout
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    script = {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}
    ours = closed_loop(fmus, get_scenario("paper"), {"mode": "mrac"}).run(30.0, 0.01)
    pairs = {"t": "time", "r": "command.r", "phi": "plant.phi", "p": "plant.p", "Delta": "plant.Delta",
             "delta_a": "controller.delta_a", "phi_m": "controller.phi_m", "u_ad": "controller.u_ad"}
    for mine, col in pairs.items():
        assert np.array_equal(script[mine], ours[col]), mine
    assert np.abs(script["r"]).max() == 1.0  # the command step at 20 s is inside the horizon


def _run_example(fmus, tmp_path, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # only fmpy and the FMUs
    return subprocess.run([sys.executable, str(EXAMPLE), str(fmus["plant"]), str(fmus["controller"]),
                           *args], capture_output=True, text=True, cwd=tmp_path, env=env, timeout=600)


def test_example_sets_integer_real_and_string_parameters_by_their_declared_type(fmus, tmp_path):
    """seed (Integer), Gamma and train_interval (Real), trainer (String), a plant Real: the run
    equals our master's with the same parameters, so each one was applied."""
    out = tmp_path / "loop.csv"
    proc = _run_example(fmus, tmp_path, "--mode", "sdmrac", "--stop-time", "2.5", "--out", str(out),
                        "--set", "seed=3", "--set", "Gamma=5", "--set", "train_interval=1",
                        "--set", "trainer=sync", "--set", "plant.W0=2")
    assert proc.returncode == 0, proc.stderr
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    u_ad = np.array([float(r["u_ad"]) for r in rows])
    params = {"mode": "sdmrac", "seed": 3, "Gamma": 5.0, "train_interval": 1.0, "trainer": "sync"}
    ours = closed_loop(fmus, get_scenario("paper"), params, {"W0": 2.0}).run(2.5, 0.01)
    assert np.array_equal(u_ad, ours["controller.u_ad"])
    other = closed_loop(fmus, get_scenario("paper"), {**params, "seed": 4}, {"W0": 2.0}).run(2.5, 0.01)
    assert not np.array_equal(u_ad, other["controller.u_ad"])  # the seed mattered


@pytest.mark.parametrize("setting, message", [
    ("sed=3", "the controller has no parameter 'sed'; did you mean 'seed'?"),
    ("seed=1.5", "seed is Integer, '1.5' is not a valid value"),
    ("plant.phi9=1", "the plant has no parameter 'phi9'; did you mean 'phi0'?"),
    ("seed", "expected NAME=VALUE"),
    ("hedging=modle", "hedging = 'modle' is not valid; expected one of model, measured, off"),
])
def test_example_refuses_a_bad_setting_in_one_line_with_exit_2(fmus, tmp_path, setting, message):
    proc = _run_example(fmus, tmp_path, "--set", setting)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f"error: --set {setting!r}: {message}"]
