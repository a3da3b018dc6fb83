"""When a run that stopped early is a result: the closed loop diverged.

A run *diverges* when the plant's state leaves the wing-rock model's validity
bound ``|phi| <= PHI_LIMIT`` [rad], ``|p| <= P_LIMIT`` [rad/s]: the plant FMU
refuses that step and the master stops.  That is an outcome of the
controller and its parameters (a slow adaptation rate against a large
uncertainty, say), not a failure of the software, so an experiment records
it as a result with status ``diverged``, the time and the bound.

The decision does not parse the FMU's log message.  The plant's own core
(:func:`fmu_plant.wing_rock.integrate`, what the FMU steps) is stepped once
more, from the last recorded state ``x(t_k)`` with the last recorded control
``delta_a(t_k)`` over one communication step ``h``, with the run's plant
parameters (the recorded row at ``t_k`` holds the values exchanged at ``t_k``,
so this is the control the plant held over the step, in either exchange
order).  The run diverged if that step ends outside the bound (or non-finite) although the
control was finite; anything else that stops a run is a failure.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from fmu_plant import wing_rock

from ..names import PLANT_PARAMETERS

#: The validity bound of the plant model, as reported.
BOUND = f"|phi| <= {wing_rock.PHI_LIMIT:g} rad, |p| <= {wing_rock.P_LIMIT:g} rad/s"


@dataclass(frozen=True)
class Divergence:
    """The state ``(phi [rad], p [rad/s])`` at ``time_s = t_k + h`` [s] that leaves :data:`BOUND`."""

    time_s: float
    phi: float
    p: float
    bound: str = BOUND

    def describe(self) -> str:
        return (f"diverged at t = {self.time_s:g} s: phi = {self.phi:.4g} rad, p = {self.p:.4g} rad/s "
                f"leaves the plant model's bound {self.bound}")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def outcome_lines(entries: Sequence[Mapping[str, Any]]) -> tuple[list[str], list[str]]:
    """``(diverged, failed)``: one ``"key: what happened"`` line per stored run entry that
    diverged or failed (``ok`` runs are left out)."""
    diverged = [f"{e['key']}: {Divergence(**e['divergence']).describe()}"
                for e in entries if e["status"] == "diverged"]
    failed = [f"{e['key']}: {e['error']}" for e in entries if e["status"] not in ("ok", "diverged")]
    return diverged, failed


def _plant_value(plant: Mapping[str, Any], name: str) -> float:
    return float(plant.get(name, PLANT_PARAMETERS[name].start))


def divergence(data: np.ndarray, step_size: float, plant: Mapping[str, Any]) -> Divergence | None:
    """The :class:`Divergence` of a run that stopped after the recorded rows ``data``, or ``None``.

    ``plant``: the run's plant parameter values (defaults: the plant FMU's);
    ``step_size`` [s].  See the module docstring for the rule.
    """
    if not len(data):
        return None
    last = data[-1]
    u = float(last["controller.delta_a"])
    if not math.isfinite(u):
        return None
    W = [_plant_value(plant, f"W{i}") for i in range(len(wing_rock.PAPER_WEIGHTS))]
    phi, p = wing_rock.integrate(W, float(last["plant.phi"]), float(last["plant.p"]), u, step_size,
                                 _plant_value(plant, "max_step"))
    if abs(phi) <= wing_rock.PHI_LIMIT and abs(p) <= wing_rock.P_LIMIT:
        return None
    t0, t_k = float(data["time"][0]), float(last["time"])
    t_next = t0 + (round((t_k - t0) / step_size) + 1) * step_size  # as the master counts t_k = t_0 + k h
    return Divergence(t_next, float(phi), float(p))
