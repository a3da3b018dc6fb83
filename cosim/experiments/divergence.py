"""When a run that stopped early is a result: the closed loop diverged.

A run *diverges* when the plant's state would leave the wing-rock model's
validity bound ``|phi| <= PHI_LIMIT`` [rad], ``|p| <= P_LIMIT`` [rad/s]: the
plant FMU refuses that step (``Discard``, with a message containing
:data:`fmu_plant.plant_behaviour.LEAVES_BOUND`) and the master stops.  That is
an outcome of the controller and its parameters (a slow adaptation rate
against a large uncertainty, say), not a failure of the software, so an
experiment records it as a result with status ``diverged``, the time and the
bound.  The decision is the plant's own (it also covers its actuator and
noise models); anything else that stops a run is a failure.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from fmu_plant.plant_behaviour import BOUND, LEAVES_BOUND

from ..master import LogRecord

#: Name of the plant instance in the experiments' loop (:func:`cosim.system.closed_loop`).
PLANT = "plant"


@dataclass(frozen=True)
class Divergence:
    """The run left :data:`BOUND` in the step ending at ``time_s = t_k + h`` [s]; ``message`` is
    the plant's own refusal (with the state it would have reached)."""

    time_s: float
    message: str
    bound: str = BOUND

    def describe(self) -> str:
        return f"diverged at t = {self.time_s:g} s: {self.message}"  # the message names the bound

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def divergence(log: Sequence[LogRecord], data: np.ndarray, step_size: float) -> Divergence | None:
    """The :class:`Divergence` of a run that stopped after the recorded rows ``data`` [one per
    ``t_k``], from the master's ``log``; ``None`` if the plant did not refuse a step for the bound.

    ``step_size`` [s]: the communication step, ``t_k = t_0 + k h`` as the master counts.
    """
    refusal = next((r for r in reversed(log) if r.instance == PLANT and r.status == "discard"), None)
    if refusal is None or LEAVES_BOUND not in refusal.message or not len(data):
        return None
    t0, t_k = float(data["time"][0]), float(data["time"][-1])
    t_next = t0 + (round((t_k - t0) / step_size) + 1) * step_size
    return Divergence(t_next, " ".join(refusal.message.split()))


def outcome_lines(entries: Sequence[Mapping[str, Any]]) -> tuple[list[str], list[str]]:
    """``(diverged, failed)``: one ``"key: what happened"`` line per stored run entry that
    diverged or failed (``ok`` runs are left out)."""
    diverged = [f"{e['key']}: {Divergence(**e['divergence']).describe()}"
                for e in entries if e["status"] == "diverged"]
    failed = [f"{e['key']}: {e['error']}" for e in entries if e["status"] not in ("ok", "diverged")]
    return diverged, failed
