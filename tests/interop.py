"""Shared setup of the interoperability tests: the loop, its yardsticks and the record of differences.

Every tool runs the same closed loop: command FMU + controller FMU (mode
``mrac``, oracle basis) + plant FMU on the paper scenario at h = 0.05 s.
Trajectories are compared as ``(phi_k, p_k, u_k)`` for ``k = 0..n``: the
plant state at ``t_k`` and the control ``delta_a`` the plant holds over
``[t_k, t_k + h]`` (each tool test maps its own recording onto this).

Yardsticks, the in-process loop on the same controller core and plant model
as the FMUs (no FMI):

* :func:`jacobi_reference` -- Jacobi, ``u_k = g_k(x_{k-1}, r_{k-1})``.  Its
  ``initial_inputs`` are what the controller sees at ``t_0`` before the
  first exchange: libcosim, ecos, the FMU container and this project's
  master set the controller's inputs from the plant and the command during
  initialisation, so they start from ``(x_0, r_0)``.
* :func:`sequential_reference` -- the FMU container's sequential mode with
  the controller stepped first: each FMU steps right after its inputs are
  set and its outputs are read after its step, so the plant holds the
  controller's output computed after the adaptation step,
  ``u_k = g_{k+1}(x_k, r_k)`` (this project's Gauss-Seidel master uses
  ``g_k(x_k, r_k)``, read before the step).

Every comparison is recorded by :func:`record` into
``build/interop/differences.json`` (and printed), for the report.
"""
from __future__ import annotations

import json
import shutil
from functools import cache
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np
import pytest

from cosim.ecos_runtime import EcosUnavailable, import_ecospy
from cosim.results import atomic_write_text
from fmu_common.scenarios import get_scenario
from cosim.names import fmu_values
from fmu_controller.config import PARAMETERS, ControllerConfig
from fmu_controller.controller import build_controller
from fmu_plant import wing_rock

SCENARIO = get_scenario("paper")
H = 0.05
STOP = SCENARIO.stop_time
N_STEPS = round(STOP / H)
CONTROLLER = {"mode": "mrac", "basis": "wing_rock"}
#: Same semantics, same arithmetic: differences come only from rounding in the tools' clocks.
TOLERANCE = 1e-12
#: The ecos CLI writes its CSV with 6 decimals (``%f``): half a unit of the last digit.
CSV_TOLERANCE = 5e-7 * (1 + 1e-9)
COLUMNS = ("phi", "p", "delta_a")
#: Where the comparisons are recorded (computed from this file, not from the working directory).
RECORD = Path(__file__).resolve().parent.parent / "build" / "interop" / "differences.json"

#: Loop connections as (source FMU role, output, destination FMU role, input).
LINKS = (("plant", "phi", "controller", "phi"), ("plant", "p", "controller", "p"),
         ("command", "r", "controller", "r"), ("controller", "delta_a", "plant", "delta_a"))
#: Start values of the loop's parameters, by FMU role, as the FMUs take them (choices as codes).
START_VALUES = {"command": fmu_values({"scenario": SCENARIO.name}, {"scenario": "Integer"}),
                "controller": fmu_values(CONTROLLER, {v.name: v.type for v in PARAMETERS}),
                "plant": {"phi0": SCENARIO.x0[0], "p0": SCENARIO.x0[1]}}
#: Ecos names of ``(phi, p, u)``: the plant's input read back after the transfer holds ``u_k``.
ECOS_LOOP = ("plant::phi", "plant::p", "plant::delta_a")


def _new_core():
    return build_controller(ControllerConfig.from_values(CONTROLLER))


def jacobi_loop(scenario, h: float, controller: Mapping[str, object],
                initial_inputs: tuple[float, float, float] | None = None) -> np.ndarray:
    """In-process Jacobi loop: ``(n + 1, 3)`` array of ``(phi, p, u)`` with
    ``u_k = g_k(x_{k-1}, r_{k-1})``; before the first exchange the controller
    sees ``initial_inputs`` (``None``: ``(x_0, r_0)``, set during initialisation)."""
    core = build_controller(ControllerConfig.from_values(dict(controller)))
    n = round(scenario.stop_time / h)
    phi, p = scenario.x0
    prev = initial_inputs or (phi, p, scenario.command(0.0))
    out = np.empty((n + 1, 3))
    for k in range(n + 1):
        u = core.evaluate(*prev).delta_a
        out[k] = (phi, p, u)
        if k == n:
            break
        r = scenario.command(k * h)
        core.advance(phi, p, r, h)
        prev = (phi, p, r)
        phi, p = wing_rock.integrate(wing_rock.PAPER_WEIGHTS, phi, p, u, h)
    return out


@cache
def jacobi_reference(initial_inputs: tuple[float, float, float] | None = None) -> np.ndarray:
    """:func:`jacobi_loop` of the interoperability loop."""
    return jacobi_loop(SCENARIO, H, CONTROLLER, initial_inputs)


@cache
def gauss_seidel_reference() -> np.ndarray:
    """``(N_STEPS + 1, 3)`` array of ``(phi, p, u)`` of our master's Gauss-Seidel scheme:
    ``u_k = g_k(x_k, r_k)`` read before the controller's step; ``u_n`` as read at the end."""
    core = _new_core()
    phi, p = SCENARIO.x0
    out = np.empty((N_STEPS + 1, 3))
    for k in range(N_STEPS + 1):
        r = SCENARIO.command(k * H)
        u = core.evaluate(phi, p, r).delta_a
        out[k] = (phi, p, u)
        if k == N_STEPS:
            break
        core.advance(phi, p, r, H)
        phi, p = wing_rock.integrate(wing_rock.PAPER_WEIGHTS, phi, p, u, H)
    return out


@cache
def sequential_reference() -> np.ndarray:
    """``(N_STEPS + 1, 3)`` array of ``(phi, p, u)`` of the sequential scheme; ``u_n`` is NaN."""
    core = _new_core()
    phi, p = SCENARIO.x0
    out = np.full((N_STEPS + 1, 3), np.nan)
    for k in range(N_STEPS + 1):
        out[k, :2] = (phi, p)
        if k == N_STEPS:
            break
        r = SCENARIO.command(k * H)
        core.advance(phi, p, r, H)
        u = core.evaluate(phi, p, r).delta_a
        out[k, 2] = u
        phi, p = wing_rock.integrate(wing_rock.PAPER_WEIGHTS, phi, p, u, H)
    return out


def require_ecospy():
    """ecospy (through :mod:`cosim.ecos_runtime`, log level ``warn``), or a skip of the calling
    test or module that says what to install."""
    try:
        ecospy = import_ecospy()
    except EcosUnavailable as exc:
        pytest.skip(str(exc), allow_module_level=True)
    ecospy.EcosLib.set_log_level("warn")
    return ecospy


def ecos_run(sim, parameter_set: str, names: tuple[str, ...] = ECOS_LOOP) -> np.ndarray:
    """Initialise an ``ecospy.EcosSimulation`` with ``parameter_set`` and step it to :data:`STOP`.

    Rows ``0..n``: the values of ``names`` after initialisation, then after every step.
    """
    EcosLib = require_ecospy().EcosLib
    assert sim.init(parameter_set=parameter_set), EcosLib.get_last_error()
    rows = np.empty((N_STEPS + 1, len(names)))
    rows[0] = [sim.get_real(n) for n in names]
    for k in range(1, N_STEPS + 1):
        sim.step(1)  # not step_until: ecos sums the steps in floating point
        rows[k] = [sim.get_real(n) for n in names]
    assert abs(sim.get_time() - STOP) < 1e-9 * STOP
    return rows


def master_trajectory(result) -> np.ndarray:
    """``(phi, p, u)`` of a run of this project's master (rows hold the exchanged values)."""
    return np.column_stack([result["plant.phi"], result["plant.p"], result["controller.delta_a"]])


def max_differences(got: np.ndarray, want: np.ndarray) -> dict[str, float]:
    """Largest absolute difference per column over the rows where both are defined."""
    diff = np.abs(np.asarray(got, dtype=float) - want)
    return {c: float(np.nanmax(diff[:, i])) for i, c in enumerate(COLUMNS)}


def record(tool: str, **entry) -> None:
    """Add ``entry`` for ``tool`` to :data:`RECORD` and print it."""
    RECORD.parent.mkdir(parents=True, exist_ok=True)
    data = json.loads(RECORD.read_text()) if RECORD.exists() else {}
    data[tool] = entry
    atomic_write_text(RECORD, json.dumps(data, indent=2, sort_keys=True) + "\n")
    print(f"{tool}: {json.dumps(entry, sort_keys=True)}")


def build_container(fmus: Mapping[str, Path], directory: Path, order: Iterable[str],
                    fmi_version: int = 2, sequential: bool = False, expose_parameters: bool = False,
                    start_values: Mapping[str, Mapping[str, object]] = START_VALUES) -> Path:
    """The loop as one FMU container (fmu-manipulation-toolbox), FMUs stepped in ``order``.

    Outputs ``plant.phi``, ``plant.p`` and ``controller.delta_a``;
    ``start_values`` (by FMU role) are built in.  ``expose_parameters`` makes
    every parameter of the embedded FMUs a container parameter, named
    ``<lowercase model name>.<parameter>`` (e.g. ``sdmraccontroller.mode``).
    """
    from fmu_manipulation_toolbox.container import FMUContainer

    directory.mkdir(parents=True, exist_ok=True)
    names = {role: Path(path).name for role, path in fmus.items()}
    for path in fmus.values():
        shutil.copy(path, directory)
    container = FMUContainer("loop", directory, fmi_version=fmi_version)
    for role in order:
        container.get_fmu(names[role])
    for src, out, dst, inp in LINKS:
        container.add_link(names[src], out, names[dst], inp)
    for role, var in (("plant", "phi"), ("plant", "p"), ("controller", "delta_a")):
        container.add_output(names[role], var, f"{role}.{var}")
    for role, values in start_values.items():
        for var, value in values.items():
            container.add_start_value(names[role], var, repr(value) if isinstance(value, float) else value)
    if expose_parameters:
        container.add_implicit_rule(auto_input=False, auto_output=False, auto_link=False,
                                    auto_parameter=True)
    name = f"loop-fmi{fmi_version}-{'-'.join(order)}{'-sequential' if sequential else ''}.fmu"
    container.make_fmu(name, step_size=H, sequential=sequential)
    return directory / name
