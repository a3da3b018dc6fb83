"""Named simulation scenarios: horizon, initial state and reference command ``r(t)``.

Shared by the master (which feeds ``r(t)`` to the controller) and by any FMU
that has to reproduce the same command, so there is one definition of each.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

#: Switching times are matched with this relative tolerance, so a time computed
#: as ``k * h`` that falls a rounding error short of a switch still switches.
_SWITCH_TOL = 1e-9


@dataclass(frozen=True)
class Scenario:
    """A piecewise-constant command: ``r(t) = value`` on ``[start, end)``, 0 elsewhere."""

    name: str
    description: str
    stop_time: float  # [s]
    x0: tuple[float, float]  # (phi0 [rad], p0 [rad/s])
    segments: tuple[tuple[float, float, float], ...]  # (start [s], end [s], r [rad])

    def command(self, t: float) -> float:
        """Reference command ``r(t)`` [rad]."""
        t = t + _SWITCH_TOL * max(1.0, abs(t))
        for start, end, value in self.segments:
            if start <= t < end:
                return value
        return 0.0


_X0_PAPER = (math.radians(1.0), math.radians(1.0))

SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("paper", "The paper's wing-rock run: 100 s, r = +1 rad on [20, 40) s and "
                 "-1 rad on [60, 80) s", 100.0, _X0_PAPER,
                 ((20.0, 40.0, 1.0), (60.0, 80.0, -1.0))),
        Scenario("steps", "Steps of varied size and sign: 0.5, 1.0, -0.5, -1.0, 0.25 and "
                 "1.25 rad over 120 s", 120.0, _X0_PAPER,
                 ((10.0, 20.0, 0.5), (25.0, 35.0, 1.0), (40.0, 50.0, -0.5), (55.0, 65.0, -1.0),
                  (70.0, 80.0, 0.25), (90.0, 105.0, 1.25))),
        Scenario("regulation", "No command: regulate the paper's initial state to zero for 30 s",
                 30.0, _X0_PAPER, ()),
    )
}


def get_scenario(name: str) -> Scenario:
    """Scenario by name; raises ``KeyError`` with the known names."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise KeyError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}") from None
