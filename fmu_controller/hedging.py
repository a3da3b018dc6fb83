"""Pseudo-control hedging: the reference model is moved back by what the actuator did not deliver.

The controller asks for ``u_cmd = -Kx x + kr r - u_ad`` (output
``delta_a_cmd``); its actuator delivers ``a(t)``.  For this plant (``B =
[0, 1]^T``, unit control effectiveness) the pseudo-control is the roll
acceleration itself, so the hedge is

    nu_h(t) = u_cmd - a(t)                                        [rad/s^2]

and the reference model becomes ``x_m_dot = A_m x_m + B_m r - B nu_h``
(:mod:`fmu_controller.reference_model` integrates it exactly).  The adaptive
law is unchanged, ``W_dot = Proj(Gamma Phi e^T P B)``, with the hedged error
``e = x - x_m`` (Johnson and Calise, "Pseudo-control hedging: a new method
for adaptive control", 2000; "Limited authority adaptive flight control for
reusable launch vehicles", J. Guidance, Control, and Dynamics 26(6), 2003).

The controller's output ``delta_a`` is ``u_cmd`` clipped to its
``delta_a_limit`` (it never commands a position its actuator cannot reach).
The rate limit is not applied to the output: ``delta_a`` is held over a step
whose length is known only at ``doStep``, and an ideal rate limiter in front
of the same ideal rate limiter changes nothing; the actuator ramps, and the
hedge follows the ramp.

Timing, one communication step ``[t_k, t_k + h]``:

* ``hedging = model``: the controller's own actuator model (this project's
  actuator, :mod:`fmu_common.actuator`, with the controller's
  ``delta_a_limit``, ``delta_a_rate_limit``, ``delta_a_delay``) is stepped in
  ``doStep(t_k, h)``, when ``h`` is known, from its state at ``t_k`` with
  the command ``delta_a(t_k)``: that gives ``a(t)`` on ``[t_k, t_k + h]``,
  piecewise linear, and the reference model is propagated over the step with
  ``nu_h(t) = u_cmd(t_k) - a(t)``.  So ``x_m(t_k)``, ``e_k`` and ``u_ad(x_k)``
  do not depend on the hedge of the step they start (it only acts from
  ``t_k`` on, through the reference model's derivative).
* ``hedging = measured``: the input ``delta_a_applied`` at ``t_k`` is the
  actuator's output ``a(t_k)``, the result of the commands before ``t_k``
  (including any delay); what the actuator does over ``[t_k, t_k + h]`` is
  known only at ``t_k + h``.  So the reference model's step ``[t_k, t_k +
  h]`` is propagated at ``t_{k+1}``, when ``a(t_{k+1})`` arrives, before
  ``e_{k+1}`` is formed: the controller keeps ``x_m(t_k)`` and the step's
  ``(r_k, u_cmd(t_k), h, a(t_k))``.  Between the two measurements the
  actuator's path is :func:`fmu_common.actuator.path_between`: ``a(t_{k+1})``
  held over the step, or, with ``delta_a_rate_limit`` given, the ideal rate
  limiter's ramp from ``a(t_k)`` to ``a(t_{k+1})``, both exact for this
  project's plant with whole-step delays.  ``phi_m``, ``p_m``, ``e_phi``,
  ``e_p`` then depend on ``delta_a_applied`` at the same instant (declared in
  the FMU's ModelStructure); ``delta_a`` and ``u_ad`` do not, so there is no
  algebraic loop, and the plant's ``delta_a_applied`` has no direct
  feedthrough from its ``delta_a`` either.
* ``hedging = off``: ``nu_h = 0``.

In every mode the output ``hedge`` is the mean of ``nu_h`` over the step that
ended at ``t_k`` (0 at the first point): the part of the command, on
average, that moved the reference model back.

Where the hedge is exactly zero over a step (no position limit reached, no
delay, no rate limit), the reference model takes its unhedged path, so the
run is bit-identical to ``hedging = off``.  A rate limit ramps at every
change of the command, so with one the hedge is never exactly zero; when the
actuator keeps up it is small, ``|gap|^2 / (2 R h)`` on average over a step
for a command jump ``gap``.

Training targets (``targets = measured``, :mod:`fmu_controller.learner`)
take the actuator's output as the input applied over each step: the model's
mean over the step, or the mean of the measured path (revised when the
measurement at the step's end arrives).  With ``off`` they take ``delta_a``.

**Why the hedged law keeps the bounded-error argument.**  With the plant
``x_dot = A x + B (a + Delta(x))`` and the matching gains ``A - B Kx = A_m``,
``B kr = B_m``, write ``a = u_cmd - nu`` (``nu``: what the actuator did not
deliver).  Then ``x_dot = A_m x + B_m r + B (Delta - u_ad) - B nu`` and, with
the hedged reference model,

    e_dot = A_m e + B (Delta - u_ad) - B (nu - nu_h).

With ``nu_h = nu`` the error dynamics are exactly those of MRAC without any
actuator limit, so the Lyapunov function ``V = e^T P e + tr(W~^T Gamma^-1
W~)`` and the projection give the same result as without hedging: ``e`` and
``W~`` are uniformly ultimately bounded, with a bound set by the
approximation error of ``W^T Phi`` (Johnson and Calise 2003, Theorem 1;
Lavretsky and Wise, "Robust and Adaptive Control", 2013, ch. 11 for the
projection-based MRAC).  Where the model or the measured path differs from
the real actuator, ``B (nu - nu_h)`` is a bounded matched disturbance in the
same equation, which the projection-based law tolerates (it adds to the
bound).  The hedge depends on ``u_ad`` (through ``u_cmd``) but enters only
the derivative of ``x_m``, and the control law does not use ``x_m`` at all,
so there is no algebraic loop in continuous or discrete time.  What hedging
does not give is boundedness of ``x_m`` itself: ``x_m`` is the Hurwitz
reference model driven by ``r`` and ``nu_h``, and ``nu_h`` stays bounded only
if the actuator has the authority to hold the plant near the reference (an
open-loop unstable plant under a position limit has a bounded region of
attraction for any controller).  The tracking error against the *unhedged*
reference model is the measure of that, and what the comparison reports.
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from fmu_common.actuator import Actuator, ActuatorState, Segment, mean_output, path_between
from fmu_common.state_schema import Schema, finite, items, list_of, optional, real, record

from .config import ControllerConfig
from .reference_model import ReferenceModel


class Pending(NamedTuple):
    """``hedging = measured``: the step from the last communication point, propagated when the
    measurement at its end arrives: command ``r`` [rad], ``u_cmd`` [rad/s^2], length ``h`` [s],
    the actuator's output ``start`` at its beginning [rad/s^2]."""

    r: float
    u_cmd: float
    h: float
    start: float


class ReferenceNow(NamedTuple):
    """The reference model at the current point and what moved it there over the last step."""

    x_m: np.ndarray
    hedge: float  # mean of nu_h over the last step [rad/s^2]
    applied: float | None  # measured: mean actuator output over the last step [rad/s^2]


def hedge_pieces(u_cmd: float, segments: list[Segment]) -> list[tuple[float, float, float]]:
    """``nu_h = u_cmd - a(t)`` on each segment ``(d, a0, slope)`` of the actuator's output:
    ``(d, u_cmd - a0, -slope)``."""
    return [(d, u_cmd - a0, -slope) for d, a0, slope in segments]


def propagate(ref: ReferenceModel, x_m: np.ndarray, r: float, h: float,
              pieces: list[tuple[float, float, float]]) -> np.ndarray:
    """``x_m`` after the step: the unhedged path where the hedge is exactly zero (bit-identical to
    no hedging), else the exact hedged one."""
    if all(n0 == 0.0 and n1 == 0.0 for _, n0, n1 in pieces):
        return ref.propagate(x_m, r, h)
    return ref.propagate_hedged(x_m, r, pieces)


class Hedging:
    """The controller's knowledge of its actuator and the hedge of each step (module docstring).

    The state is the modelled actuator (``model``), the last step waiting for
    its measurement (``measured``) and the last step's mean hedge.  Methods
    that compute are pure; :meth:`commit` takes the new state.
    """

    def __init__(self, config: ControllerConfig) -> None:
        self.mode = config.hedging
        self.actuator = Actuator(config.delta_a_limit, config.delta_a_rate_limit, config.delta_a_delay)
        self.state = ActuatorState()
        self.pending: Pending | None = None
        self.hedge = 0.0
        #: An actuator model without limit, rate limit or delay predicts a = delta_a = u_cmd:
        #: nu_h = 0, so ``model`` then skips the model (and takes the unhedged path, also for a
        #: command that is not finite).
        a = self.actuator
        self.modelled = bool(a.limit or a.rate or a.delay)

    def limit(self, u_cmd: float) -> float:
        """``delta_a``: the command clipped to the position limit (the command itself without one)."""
        return self.actuator.saturate(u_cmd)

    def reference_now(self, ref: ReferenceModel, x_m: np.ndarray,
                      applied: float | None) -> ReferenceNow:
        """The reference model at the current point from its stored state ``x_m``: with
        ``measured``, the last step propagated with the measured ``applied`` [rad/s^2]."""
        if self.mode != "measured" or self.pending is None:
            return ReferenceNow(x_m, self.hedge, None)
        if applied is None:
            raise ValueError("hedging = measured needs the actuator's output delta_a_applied")
        last = self.pending
        path = path_between(last.start, applied, last.h, self.actuator.rate)
        x_now = propagate(ref, x_m, last.r, last.h, hedge_pieces(last.u_cmd, path))
        mean = mean_output(path)
        return ReferenceNow(x_now, last.u_cmd - mean, mean)

    def step(self, ref: ReferenceModel, x_m: np.ndarray, r: float, u_cmd: float, delta_a: float,
             t: float, h: float, applied: float | None) -> tuple[np.ndarray, float, Any]:
        """The step ``[t, t + h]`` from the current reference state ``x_m``: ``(x_m to store, input
        the actuator applies on average [rad/s^2] (as far as known now), new state for
        :meth:`commit`)``.  ``ValueError`` from a delay line asked to go back in time."""
        if self.mode == "model" and self.modelled:
            if not math.isfinite(delta_a):
                raise ValueError(f"the command delta_a = {delta_a!r} is not finite")
            segments, state = self.actuator.step(self.state, t, h, delta_a)
            mean = mean_output(segments)
            x_next = propagate(ref, x_m, r, h, hedge_pieces(u_cmd, segments))
            return x_next, mean, (state, None, u_cmd - mean)
        if self.mode == "measured":  # propagated when the step's end is measured
            return x_m, delta_a, (self.state, Pending(r, u_cmd, h, float(applied)), self.hedge)
        return ref.propagate(x_m, r, h), delta_a, (self.state, None, 0.0)

    def commit(self, new: Any) -> None:
        self.state, self.pending, self.hedge = new

    def get_state(self) -> dict[str, Any]:
        return {"position": self.state.position,
                "history": [list(entry) for entry in self.state.history],
                "pending": list(self.pending) if self.pending is not None else None,
                "hedge": self.hedge}

    @staticmethod
    def state_schema() -> Schema:
        """What :meth:`set_state` accepts (:mod:`fmu_common.state_schema`)."""
        return record({"position": real, "history": list_of(items(finite, real)),
                       "pending": optional(items(real, real, finite, real)), "hedge": real})

    def set_state(self, state: dict[str, Any]) -> None:
        self.state = ActuatorState(float(state["position"]),
                                   tuple((float(t), float(u)) for t, u in state["history"]))
        pending = state["pending"]
        self.pending = Pending(*(float(v) for v in pending)) if pending is not None else None
        self.hedge = float(state["hedge"])
