"""Named held-out conditions of the tuned comparison: a scenario, plant overrides, what the controller is told.

Every condition runs the paper's loop (h = 0.01 s, Gauss-Seidel) with the
scenario and plant parameters below.  Nothing of it is told to the
controller, except in the actuator conditions (:data:`ACTUATORS`), which
come in three variants that differ only in the controller's hedging
(:mod:`fmu_controller.hedging`):

* ``<actuator>_model``: the controller is told its actuator (its
  ``delta_a_limit``, ``delta_a_rate_limit``, ``delta_a_delay`` are the
  plant's) and hedges with that model;
* ``<actuator>_measured``: it is told nothing and hedges with the plant's
  ``delta_a_applied``;
* ``<actuator>_off``: it is told nothing and does not hedge (the controller
  before hedging existed).

The conditions (the measurements that chose their numbers are in
docs/compare.md, "Conditions"):

* ``paper``: the tuning set, the paper's scenario and plant, no noise.
* ``steps``: the ``steps`` command scenario (six steps of varied size and
  sign over 120 s).
* ``noise``: sensor noise of std 0.01 rad on ``phi`` and 0.05 rad/s on ``p``;
  the plant's noise seed is the run's seed (see :func:`plant_values`).
* ``saturation_*``: ``|delta_a| <= 3 rad/s^2`` and ``|d delta_a / dt| <= 20
  rad/s^3``: both limits act on the paper's command, and oracle MRAC and the
  baseline still track.
* ``saturation_tight``: 2.75 rad/s^2 and 20 rad/s^3, where the baseline
  diverges.
* ``rate_limit``: 10 rad/s^3 alone.
* ``delay``: a transport delay of 0.05 s (5 steps).
* ``chowdhary``: Chowdhary & Johnson's concurrent-learning wing rock,
  ``W* = [0.8, 0.2314, 0.6918, -0.6245, 0.0095, 0.0214]``.
* ``elzebda``: Elzebda, Nayfeh & Mook (1989, J. Aircraft 26(8)) at 25 deg
  angle of attack as scaled by Cho, Shin, Kim & Tsourdos (2018, IEEE TAC
  63(3)), ``W* = [0, -18.59521, 15.162375, -62.45153, 9.54708, 21.45291]``;
  close to infeasible for this loop at the paper's command, kept because a
  divergence is a result, and beside it:
* ``elzebda_tenth``: the same coefficients times 0.1 (our choice, not from
  the literature): still strongly unstable in open loop, but trackable.
* ``non_wing_rock``: ``W = 0`` plus the plant's extra term ``U_sin sin(2
  phi) cos(p) + U_bump exp(-((phi - 0.5)^2 + p^2) / (2 0.3^2))`` with
  ``U_sin = 2``, ``U_bump = 3`` rad/s^2 (:mod:`fmu_plant.wing_rock`), outside
  the oracle basis.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from fmu_plant.wing_rock import PAPER_WEIGHTS

from .spec import SpecError

#: The weights' plant parameter names.
_W = tuple(f"W{i}" for i in range(len(PAPER_WEIGHTS)))

#: Sensor noise of the ``noise`` condition: std on phi [rad] and on p [rad/s].
NOISE = {"sensor_noise_phi": 0.01, "sensor_noise_p": 0.05}

CHOWDHARY_WEIGHTS = (0.8, 0.2314, 0.6918, -0.6245, 0.0095, 0.0214)
ELZEBDA_WEIGHTS = (0.0, -18.59521, 15.162375, -62.45153, 9.54708, 21.45291)


@dataclass(frozen=True)
class Condition:
    """A scenario, plant parameter overrides and controller parameter overrides (what the
    controller is told); ``noisy``: the plant's noise seed follows the run."""

    name: str
    description: str
    scenario: str = "paper"
    plant: tuple[tuple[str, Any], ...] = ()
    controller: tuple[tuple[str, Any], ...] = ()

    @property
    def noisy(self) -> bool:
        values = dict(self.plant)
        return any(values.get(k, 0.0) > 0.0 for k in NOISE)

    def plant_values(self, seed: int) -> dict[str, Any]:
        """The plant overrides of a run with ``seed``; with noise ``plant.seed = seed`` as well, so
        the seeds vary the noise sequence too."""
        values = dict(self.plant)
        if self.noisy:
            values["seed"] = seed
        return values


def _weights(W: tuple[float, ...]) -> tuple[tuple[str, float], ...]:
    return tuple(zip(_W, (float(w) for w in W)))


#: The actuator conditions: name, description, (limit [rad/s^2], rate limit [rad/s^3], delay [s]).
ACTUATORS: tuple[tuple[str, str, tuple[float, float, float]], ...] = (
    ("saturation", "|delta_a| <= 3 rad/s^2, rate <= 20 rad/s^3", (3.0, 20.0, 0.0)),
    ("saturation_tight", "|delta_a| <= 2.75 rad/s^2, rate <= 20 rad/s^3", (2.75, 20.0, 0.0)),
    ("rate_limit", "rate <= 10 rad/s^3", (0.0, 10.0, 0.0)),
    ("delay", "transport delay 0.05 s", (0.0, 0.0, 0.05)),
)
#: The hedging variants of each actuator condition and what each tells the controller.
HEDGING_VARIANTS = ("model", "measured", "off")


def _actuator_conditions() -> tuple[Condition, ...]:
    out = []
    for name, text, (limit, rate, delay) in ACTUATORS:
        plant = tuple((k, v) for k, v in (("delta_a_limit", limit), ("delta_a_rate_limit", rate),
                                          ("delta_a_delay", delay)) if v)
        told = {"model": (("hedging", "model"), *plant),
                "measured": (("hedging", "measured"),), "off": (("hedging", "off"),)}
        for variant in HEDGING_VARIANTS:
            what = {"model": "controller told it, hedging with its model",
                    "measured": "controller hedging with the measured delta_a_applied",
                    "off": "no hedging"}[variant]
            out.append(Condition(f"{name}_{variant}", f"{text}; {what}", plant=plant,
                                 controller=told[variant]))
    return tuple(out)


CONDITIONS: dict[str, Condition] = {c.name: c for c in (
    Condition("paper", "tuning set: paper scenario and plant, no noise"),
    Condition("steps", "the 'steps' command scenario (120 s)", scenario="steps"),
    Condition("noise", "sensor noise 0.01 rad on phi, 0.05 rad/s on p", plant=tuple(NOISE.items())),
    *_actuator_conditions(),
    Condition("chowdhary", "Chowdhary & Johnson wing rock W*", plant=_weights(CHOWDHARY_WEIGHTS)),
    Condition("elzebda", "Elzebda, Nayfeh & Mook 1989, 25 deg AoA, scaled as Cho et al. 2018",
              plant=_weights(ELZEBDA_WEIGHTS)),
    Condition("elzebda_tenth", "the elzebda coefficients times 0.1",
              plant=_weights(tuple(0.1 * w for w in ELZEBDA_WEIGHTS))),
    Condition("non_wing_rock", "W = 0 plus U_sin sin(2 phi) cos(p) + U_bump bump, U = (2, 3) rad/s^2",
              plant=(*_weights((0.0,) * 6), ("U_sin", 2.0), ("U_bump", 3.0))),
)}


def get_condition(name: str) -> Condition:
    """The condition called ``name``; :class:`SpecError` naming the known ones otherwise."""
    try:
        return CONDITIONS[name]
    except KeyError:
        raise SpecError(f"unknown condition {name!r}; known: {', '.join(CONDITIONS)}") from None

