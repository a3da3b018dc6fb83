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

The measured values that chose the numbers (oracle MRAC at
Gamma = 10 unless said, paper scenario, seed 0; the deep modes' values were
measured with the earlier MRGeN-target training):

* ``paper``: the tuning set, the paper's scenario and plant, no noise.
* ``steps``: the ``steps`` command scenario (six steps of varied size and
  sign over 120 s).
* ``noise``: sensor noise of std 0.01 rad on ``phi`` and 0.05 rad/s on ``p``
  (the values of issue 12's measurement); the plant's noise seed is the
  run's seed (see :func:`plant_values`).
* ``saturation_*``: ``|delta_a| <= 3 rad/s^2`` and ``|d delta_a / dt| <= 20
  rad/s^3``.  Unlimited, the command reaches 5.45 rad/s^2 and jumps by 4
  rad/s^2 in one step (400 rad/s^3) at every command change, so both limits
  act; with them oracle MRAC still tracks (RMS e_phi 0.040 vs 0.027 rad) and
  the baseline stays bounded (0.337 vs 0.325), while 2 rad/s^2 and 10 rad/s^3
  made the baseline and MRAC diverge (infeasible).
  Without hedging, oracle MRAC at Gamma = 100 winds up (RMS 0.060 rad,
  ``|W|`` 18) and RBF-MRAC and the deep modes diverge (measured before hedging).
* ``saturation_tight``: 2.75 rad/s^2 and 20 rad/s^3, where the baseline
  diverges (25 s) and so do unhedged oracle MRAC at Gamma = 100 (27 s),
  RBF-MRAC and DMRAC; hedged oracle MRAC tracks within 0.04 rad.
* ``rate_limit``: 10 rad/s^3 alone (a command step of 4 rad/s^2 takes 0.4
  s): unhedged oracle MRAC at Gamma = 100 diverges at 23 s, hedged it tracks
  within 0.031 rad (5 rad/s^3 is infeasible for every controller here).
* ``delay``: a transport delay of 0.05 s (5 steps): unhedged oracle MRAC at
  Gamma = 100 diverges at 24 s, hedged (model or measured, which agree bit
  for bit for a whole-step delay) it tracks within 0.010 rad.
* ``chowdhary``: Chowdhary & Johnson's concurrent-learning wing rock,
  ``W* = [0.8, 0.2314, 0.6918, -0.6245, 0.0095, 0.0214]``.
* ``elzebda``: Elzebda, Nayfeh & Mook (1989, J. Aircraft 26(8)) at 25 deg
  angle of attack as scaled by Cho, Shin, Kim & Tsourdos (2018, IEEE TAC
  63(3)), ``W* = [0, -18.59521, 15.162375, -62.45153, 9.54708, 21.45291]``.
  At the paper's command it is close to infeasible for this loop: the
  baseline, RBF-MRAC (Gamma = 100), DMRAC (Gamma = 100) and S-DMRAC (Gamma =
  10) diverge within 0.1 s, oracle MRAC survives with commands up to 1.7e3
  rad/s^2 (Gamma = 10) or 88 rad/s^2 (Gamma = 100).  It is kept (a divergence
  is a result), and beside it:
* ``elzebda_tenth``: the same coefficients times 0.1 (our choice, not from
  the literature): open loop still strongly unstable (``W2 = 1.52 /s``), but
  oracle MRAC (0.049) and RBF-MRAC (0.042) track with commands of about 6
  rad/s^2.
* ``non_wing_rock``: ``W = 0`` plus the plant's extra term ``U_sin sin(2
  phi) cos(p) + U_bump exp(-((phi - 0.5)^2 + p^2) / (2 0.3^2))`` with
  ``U_sin = 2``, ``U_bump = 3`` rad/s^2 (:mod:`fmu_plant.wing_rock`), outside
  the oracle basis: baseline 0.65, oracle MRAC 0.118, RBF-MRAC 0.040, S-DMRAC
  0.095 rad.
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

