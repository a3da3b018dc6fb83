"""The loop as one FMU container (fmu-manipulation-toolbox 2.0), simulated by fmpy.

The container is a fixed-step master inside an FMU.  Its default mode is
Jacobi with a value exchange during initialisation, whatever the order of
the embedded FMUs: it matches :func:`tests.interop.jacobi_reference` in FMI
2.0 and in FMI 3.0.  Its sequential mode steps the FMUs one after the
other, each right after its inputs were set from the outputs of the FMUs
before it.  Only the orders that step the controller first reproduce a
meaningful loop (the command must not be stepped before the controller,
or the controller sees r(t_k + h) with x(t_k)); they match
:func:`tests.interop.sequential_reference`, and in mode ``baseline``, where
the controller has no adaptive state, our Gauss-Seidel master bit for bit.
"""
from __future__ import annotations

import itertools
import logging

import numpy as np
import pytest
from fmpy import simulate_fmu

from cosim.names import CHOICES
from cosim.system import closed_loop
from tests.interop import (H, SCENARIO, START_VALUES, STOP, TOLERANCE, build_container,
                           jacobi_reference, master_trajectory, max_differences, record,
                           sequential_reference)

pytestmark = pytest.mark.slow  # third-party tool

OUTPUTS = ["plant.phi", "plant.p", "controller.delta_a"]
ROLES = ("command", "controller", "plant")


@pytest.fixture(autouse=True)
def quiet_builder():
    """The builder logs one warning per unconnected output (45 for the controller)."""
    logging.disable(logging.WARNING)
    yield
    logging.disable(logging.NOTSET)


def _simulate(fmu, start_values=None) -> np.ndarray:
    res = simulate_fmu(str(fmu), start_time=0.0, stop_time=STOP, output_interval=H,
                       start_values=start_values or {}, output=OUTPUTS)
    return np.column_stack([res[c] for c in OUTPUTS])


def _sequential_xu(recorded: np.ndarray) -> np.ndarray:
    """In sequential mode the plant holds, over [t_k, t_k+1], the output recorded at t_k+1."""
    xu = np.full_like(recorded, np.nan)
    xu[:, :2] = recorded[:, :2]
    xu[:-1, 2] = recorded[1:, 2]
    return xu


def test_jacobi_container_matches_the_jacobi_reference_in_fmpy(fmus, tmp_path, interop_master):
    fmu = build_container(fmus, tmp_path, ("command", "controller", "plant"))
    got = _simulate(fmu)
    diff = max_differences(got, jacobi_reference())
    record("FMU container FMI 2.0 (Jacobi) in fmpy", **diff,
           vs_our_jacobi_master=max_differences(got, master_trajectory(interop_master["jacobi"])))
    assert max(diff.values()) < TOLERANCE


def test_fmi3_container_matches_the_jacobi_reference_in_fmpy(fmi3_container):
    got = _simulate(fmi3_container, {"sdmraccontroller.mode": CHOICES["mode"].code_of("mrac")})
    diff = max_differences(got, jacobi_reference())
    record("FMU container FMI 3.0 (Jacobi) in fmpy", **diff)
    assert max(diff.values()) < TOLERANCE


def test_sequential_container_matches_only_when_the_controller_steps_first(fmus, tmp_path):
    matching = []
    for order in itertools.permutations(ROLES):
        got = _sequential_xu(_simulate(build_container(fmus, tmp_path, order, sequential=True)))
        diff = max_differences(got, sequential_reference())
        if max(diff.values()) < TOLERANCE:
            matching.append(order)
            record(f"FMU container FMI 2.0 (sequential {', '.join(order)}) in fmpy", **diff)
    assert matching == [("controller", "command", "plant"), ("controller", "plant", "command")]


def test_sequential_container_without_adaptation_is_our_gauss_seidel_master(fmus, tmp_path):
    """With no adaptive state, reading the controller after its step changes nothing."""
    start = {**START_VALUES, "controller": {"mode": CHOICES["mode"].code_of("baseline")}}
    got = _sequential_xu(_simulate(build_container(fmus, tmp_path, ("controller", "plant", "command"),
                                                   sequential=True, start_values=start)))
    ours = master_trajectory(closed_loop(fmus, SCENARIO, {"mode": "baseline"},
                                         command_fmu=True).run(STOP, H))
    diff = max_differences(got, ours)
    record("FMU container FMI 2.0 (sequential, mode baseline) vs our master (gauss-seidel)", **diff)
    assert max(diff.values()) < TOLERANCE
