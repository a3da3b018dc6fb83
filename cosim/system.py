"""The project's closed loop as a co-simulation: controller FMU + plant FMU + command source."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

from fmu_common.scenarios import Scenario

from .master import CoSimulation, LogRecord

#: Connections of the closed loop (the command comes from the ``command.r`` source).
CONNECTIONS: tuple[tuple[str, str], ...] = (
    ("plant.phi", "controller.phi"),
    ("plant.p", "controller.p"),
    ("command.r", "controller.r"),
    ("controller.delta_a", "plant.delta_a"),
)


def closed_loop(fmus: Mapping[str, Path], scenario: Scenario,
                controller: Mapping[str, Any] | None = None,
                plant: Mapping[str, Any] | None = None,
                algorithm: str = "gauss-seidel", echo_log=None) -> CoSimulation:
    """A :class:`CoSimulation` of ``scenario``: the plant starts at ``scenario.x0``.

    ``controller`` and ``plant`` are extra parameter values by variable name;
    the controller is stepped first, so in Gauss-Seidel order the plant gets
    the command computed from the same instant's measurement.
    """
    plant_params = {"phi0": scenario.x0[0], "p0": scenario.x0[1], **(plant or {})}
    return CoSimulation(
        {"controller": fmus["controller"], "plant": fmus["plant"]},
        connections=CONNECTIONS,
        parameters={"controller": dict(controller or {}), "plant": plant_params},
        sources={"command.r": scenario.command},
        order=["controller", "plant"],
        algorithm=algorithm,
        echo_log=echo_log,
    )


def print_problems(rec: LogRecord) -> None:
    """Log echo for the command line: warnings and worse, one line each."""
    if rec.status in ("warning", "discard", "error", "fatal"):
        print(f"[{rec.instance}] {rec.status}: {rec.message}")
