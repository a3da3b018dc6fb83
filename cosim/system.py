"""The project's closed loop as a co-simulation: controller FMU + plant FMU + command.

The command ``r(t)`` comes either from the master's ``command.r`` time source
or from the command FMU (instance ``command``, output ``r``): both compute
``Scenario.command(t_k)`` at every communication point ``t_k`` and the
recorded column is ``command.r`` in both cases, so the two systems give
bit-identical results.  ``r`` has no inputs and no direct feedthrough, so the
command FMU's value at ``t_k`` is the same wherever it sits in the stepping
order of this master (which exchanges values only at communication points);
it is placed first, and the controller before the plant, so that in
Gauss-Seidel order the plant gets the command computed from the same
instant's measurement.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import math

from fmu_command.command_behaviour import MAX_COMMUNICATION_STEP as _COMMAND_MAX_STEP
from fmu_common.scenarios import Scenario
from fmu_controller.controller_behaviour import MAX_COMMUNICATION_STEP as _CONTROLLER_MAX_STEP
from fmu_plant.plant_behaviour import MAX_COMMUNICATION_STEP as _PLANT_MAX_STEP

from .master import CoSimulation, LogRecord

#: Largest communication step [s] that every FMU of the loop accepts: the limits the FMUs
#: themselves check in ``doStep``.
MAX_STEP: float = min(_COMMAND_MAX_STEP, _CONTROLLER_MAX_STEP, _PLANT_MAX_STEP)

#: Connections of the closed loop; ``command.r`` is the source or the command FMU's output.  The
#: plant's actuator output feeds the controller's ``delta_a_applied`` (used by ``hedging =
#: measured``; it has no direct feedthrough, so it adds no loop within a step).
CONNECTIONS: tuple[tuple[str, str], ...] = (
    ("plant.phi", "controller.phi"),
    ("plant.p", "controller.p"),
    ("command.r", "controller.r"),
    ("controller.delta_a", "plant.delta_a"),
    ("plant.delta_a_applied", "controller.delta_a_applied"),
)

#: Stepping order of the all-FMU loop (see the module docstring).
FMU_ORDER: tuple[str, ...] = ("command", "controller", "plant")


def step_problem(step_size: float) -> str | None:
    """Why the loop's FMUs would refuse communication step ``step_size`` [s] at t = 0, or ``None``."""
    if not (math.isfinite(step_size) and 0.0 < step_size <= MAX_STEP):
        return (f"the communication step must be in (0, {MAX_STEP:g}] s (the largest step the "
                f"controller and plant FMUs accept)")
    return None


def loop_parameters(scenario: Scenario, controller: Mapping[str, Any] | None = None,
                    plant: Mapping[str, Any] | None = None,
                    scenario_start: float = 0.0) -> dict[str, dict[str, Any]]:
    """Parameter values of the loop's FMUs for ``scenario``.

    The plant starts at ``scenario.x0`` (unless ``plant`` overrides
    ``phi0``/``p0``), the command FMU plays ``scenario`` from ``scenario_start``
    [s] on; ``controller`` and ``plant`` are extra values by variable name.
    """
    command = {"scenario": scenario.name}
    if scenario_start:
        command["scenario_start"] = float(scenario_start)
    return {"command": command,
            "controller": dict(controller or {}),
            "plant": {"phi0": scenario.x0[0], "p0": scenario.x0[1], **(plant or {})}}


def closed_loop(fmus: Mapping[str, Path], scenario: Scenario,
                controller: Mapping[str, Any] | None = None,
                plant: Mapping[str, Any] | None = None,
                algorithm: str = "gauss-seidel", echo_log=None,
                command_fmu: bool = False, scenario_start: float = 0.0) -> CoSimulation:
    """A :class:`CoSimulation` of ``scenario`` (see :func:`loop_parameters`).

    With ``command_fmu`` the command comes from ``fmus["command"]`` instead of
    the master's source; the controller is stepped before the plant, so in
    Gauss-Seidel order the plant gets the command computed from the same
    instant's measurement.  ``scenario_start`` [s] moves the command on the
    time axis, ``r(t) = r_scenario(t - scenario_start)``: with a run started
    at that time the loop plays the scenario as a run from 0 does.
    """
    parameters = loop_parameters(scenario, controller, plant, scenario_start)
    if command_fmu:
        return CoSimulation({name: fmus[name] for name in FMU_ORDER}, connections=CONNECTIONS,
                            parameters=parameters, order=FMU_ORDER, algorithm=algorithm,
                            echo_log=echo_log)
    del parameters["command"]
    return CoSimulation(
        {"controller": fmus["controller"], "plant": fmus["plant"]},
        connections=CONNECTIONS,
        parameters=parameters,
        sources={"command.r": scenario.command if not scenario_start else
                 (lambda t: scenario.command(t - scenario_start))},
        order=["controller", "plant"],
        algorithm=algorithm,
        echo_log=echo_log,
    )


def print_problems(rec: LogRecord) -> None:
    """Log echo for the command line: warnings and worse, one line each."""
    if rec.status in ("warning", "discard", "error", "fatal"):
        print(f"[{rec.instance}] {rec.status}: {rec.message}")
