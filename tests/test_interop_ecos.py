"""Ecos runs the loop: through ecospy's API, from the exported SSP, and as the native ``ecos`` CLI.

Ecos's fixed-step algorithm is Jacobi with a value exchange during
initialisation and hands every FMU the same step size, so it reproduces
:func:`tests.interop.jacobi_reference` bit for bit.  The CLI is a native
process, started here with an empty environment (but ``TMPDIR`` and, for
ecos's own ``libtbb.so.12``, ``LD_LIBRARY_PATH``): the FMUs start their Python themselves.  Its CSV has 6 decimals, which bounds the comparison to half a unit of the 6th.
Ecos unpacks SSP archives into the temporary folder and leaves them there,
so every test points ``TMPDIR`` at its own folder.
"""
from __future__ import annotations

import csv
import subprocess

import numpy as np
import pytest

from cosim.ecos_cli import ecos_env, ecos_simulate_args
from cosim.names import CHOICES
from cosim.ssp import PARAMETER_SET
from tests.interop import (CSV_TOLERANCE, ECOS_LOOP, H, LINKS, N_STEPS, START_VALUES, STOP,
                           TOLERANCE, ecos_run, jacobi_reference, master_trajectory,
                           max_differences, record, require_ecospy)

pytestmark = pytest.mark.slow  # third-party tool

ecospy = require_ecospy()
EcosLib, EcosSimulation = ecospy.EcosLib, ecospy.EcosSimulation
EcosSimulationStructure = ecospy.EcosSimulationStructure
#: The code of mode mrac, as the controller FMU's Integer parameter takes it.
MRAC = CHOICES["mode"].code_of("mrac")


@pytest.fixture(autouse=True)
def own_tmpdir(tmp_path, monkeypatch):
    monkeypatch.setenv("TMPDIR", str(tmp_path))


def test_ecos_api_with_a_parameter_set_including_choices(fmus):
    ss = EcosSimulationStructure()
    for role in ("command", "controller", "plant"):
        ss.add_model(role, str(fmus[role]))
    for src, out, dst, inp in LINKS:
        ss.make_real_connection(f"{src}::{out}", f"{dst}::{inp}")
    ss.add_parameter_set("start", {f"{role}::{var}": value for role, values in START_VALUES.items()
                                   for var, value in values.items()})
    with EcosSimulation(structure=ss, step_size=H) as sim:
        got = ecos_run(sim, "start")
        assert CHOICES["mode"].name_of(sim.get_integer("controller::mode")) == "mrac"
        sim.terminate()
    diff = max_differences(got, jacobi_reference())
    record("ecos (ecospy API)", **diff)
    assert max(diff.values()) < TOLERANCE


def test_ecos_runs_the_exported_ssp_with_its_named_parameter_set(interop_ssp, interop_master):
    with EcosSimulation(ssp_path=str(interop_ssp), step_size=H) as sim:
        got = ecos_run(sim, PARAMETER_SET)  # without the name, ecos applies no binding at all
        assert CHOICES["scenario"].name_of(sim.get_integer("command::scenario")) == "paper"
        sim.terminate()
    diff = max_differences(got, jacobi_reference())
    record("ecos (ecospy, SSP)", **diff,
           vs_our_jacobi_master=max_differences(got, master_trajectory(interop_master["jacobi"])))
    assert max(diff.values()) < TOLERANCE


def test_native_ecos_cli_runs_the_exported_ssp(interop_ssp, tmp_path):
    args = ecos_simulate_args(interop_ssp, H, STOP, parameter_set=PARAMETER_SET)
    proc = subprocess.run(args, cwd=tmp_path, env=ecos_env({"TMPDIR": str(tmp_path)}),
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"rc {proc.returncode}: {proc.stdout[-2000:]} {proc.stderr[-2000:]}"
    with open(tmp_path / f"{interop_ssp.stem}.csv", newline="") as f:
        rows = list(csv.reader(f, skipinitialspace=True))
    header = [h.split("[")[0] for h in rows[0]]  # "plant::phi[REAL]" -> "plant::phi"
    data = np.array([[row[header.index(n)] for n in ("time", *ECOS_LOOP)] for row in rows[1:]], dtype=float)
    assert len(data) == N_STEPS + 1 and data[-1, 0] == pytest.approx(STOP)
    got = data[:, 1:]
    diff = max_differences(got, jacobi_reference())
    record("ecos CLI (native process, SSP)", **diff, note="CSV with 6 decimals")
    assert max(diff.values()) <= CSV_TOLERANCE


def test_ecos_runs_an_fmi3_container_of_the_loop(fmi3_container):
    ss = EcosSimulationStructure()
    ss.add_model("loop", str(fmi3_container))
    ss.add_parameter_set("start", {"loop::sdmraccontroller.mode": MRAC})
    with EcosSimulation(structure=ss, step_size=H) as sim:
        got = ecos_run(sim, "start", ("loop::plant.phi", "loop::plant.p", "loop::controller.delta_a"))
        sim.terminate()
    diff = max_differences(got, jacobi_reference())
    record("ecos (ecospy API, FMI 3.0 container)", **diff)
    assert max(diff.values()) < TOLERANCE


def test_ecos_reads_back_an_fmi3_choice_parameter(fmi3_container):
    """An Integer: ecos 0.7.2 reads FMI 3.0 Strings back as '' (the choices were Strings)."""
    ss = EcosSimulationStructure()
    ss.add_model("loop", str(fmi3_container))
    ss.add_parameter_set("start", {"loop::sdmraccontroller.mode": MRAC})
    with EcosSimulation(structure=ss, step_size=H) as sim:
        assert sim.init(parameter_set="start"), EcosLib.get_last_error()
        mode = sim.get_integer("loop::sdmraccontroller.mode")
        sim.terminate()
    assert mode == MRAC


@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="ecos 0.7.2's CLI dies with a floating point exception (SIGFPE, rc -8) right "
                   "after 'Simulation commencing' when the run has fewer than 10 steps (it works from 10 "
                   "steps up); ecos_simulate_args refuses such runs")
def test_native_ecos_cli_runs_fewer_than_10_steps(interop_ssp, tmp_path):
    args = ecos_simulate_args(interop_ssp, H, 10 * H, parameter_set=PARAMETER_SET)
    args[args.index("--stopTime") + 1] = repr(5 * H + H / 2)  # 5 steps, past the helper's guard
    proc = subprocess.run(args, cwd=tmp_path, env=ecos_env({"TMPDIR": str(tmp_path)}),
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"rc {proc.returncode}: {proc.stderr[-500:]}"
