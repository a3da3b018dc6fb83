"""The aileron actuator between the command ``delta_a`` and the roll dynamics, free of any FMI code.

One model for both sides of the loop: the plant FMU's actuator
(:mod:`fmu_plant.plant_behaviour`) and the controller's model of its
actuator for pseudo-control hedging (:mod:`fmu_controller.hedging`) are this
code, so a controller told the plant's limits predicts its actuator exactly.

The command ``u_c`` [rad/s^2] is held constant over each communication step
(zero-order hold on the master's grid).  It passes, in this order, through

    transport delay    u_d(t) = u_c(t - tau)                  (u_c = 0 before the first step)
    position limit     u_s(t) = clip(u_d(t), -L, L)
    rate limit         a'(t)  = R sign(u_s(t) - a(t)) while a(t) != u_s(t), else a(t) = u_s(t)

and the actuator output ``a(t)`` [rad/s^2] is what enters ``p_dot = a + Delta``.
``L = 0`` means no position limit, ``R = 0`` no rate limit (``a = u_s``), ``tau = 0`` no delay.

Delay: the delayed held command is itself piecewise constant, switching at the
instants ``t_j + tau`` (``t_j``: the communication points at which commands
were given), so the delay is exact for any ``tau`` and any sequence of step
sizes: a step is split at each switch inside it, nothing is interpolated.  A
switch within ``SWITCH_TOLERANCE * h`` (plus a few rounding units of ``t``) of
a communication point is taken to be at it, so a delay of ``k`` whole steps
shifts the input by exactly ``k`` steps, bit for bit.  (Refusing delays that
are not whole steps would also rule out variable step sizes; interpolating
the command would invent values the controller never sent.)

Rate limit: an ideal rate-limited actuator.  Over a piece of constant target
``u_s`` it ramps from ``a0`` toward ``u_s`` at slope ``+-R`` and holds once it
reaches it, so inside a communication step the input is piecewise linear in
time (integrated as such, not held).  At the communication points this gives
the discrete rule ``a_{k+1} = a_k + clip(u_s - a_k, -R h, R h)`` for a
constant target over the step.  The ramp, rather than holding the new value
over the step, keeps the actuator the same physical device at any
communication step: holding each step's end value over the step would apply
it up to ``h`` early, so the response would change with ``h``.  The position limit acts on the target, so
an actuator that starts inside ``[-L, L]`` stays there.  The actuator starts
at ``a = 0`` (neutral).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

#: Switch instants this close to a communication point, relative to the step, are taken to be at it.
SWITCH_TOLERANCE = 1e-9

#: One input segment of a step: (duration [s], input at its start [rad/s^2], slope [rad/s^3]).
Segment = tuple[float, float, float]


class ActuatorState(NamedTuple):
    """What the actuator remembers: its output ``position`` [rad/s^2] and the commands still to come.

    ``history`` holds ``(t_j, u_j)``: command ``u_j`` given at communication
    point ``t_j`` [s]; only entries that can still matter are kept (the one in
    effect at the last communication point and the later ones).  Empty
    without a delay.
    """

    position: float = 0.0
    history: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class Actuator:
    """Position limit ``limit`` [rad/s^2], rate limit ``rate`` [rad/s^3], delay ``delay`` [s]; 0 = none."""

    limit: float = 0.0
    rate: float = 0.0
    delay: float = 0.0
    #: No delay and no rate limit: the output over a step is the saturated command, held.
    held: bool = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "held", not (self.delay or self.rate))

    def saturate(self, u: float) -> float:
        """``clip(u, -limit, limit)``, or ``u`` without a limit."""
        if self.limit:
            return min(max(u, -self.limit), self.limit)
        return u

    def step(self, state: ActuatorState, t: float, h: float,
             command: float) -> tuple[list[Segment], ActuatorState]:
        """The input over ``[t, t + h]`` for ``command`` given at ``t``, and the state at ``t + h``.

        The segments' durations add up to ``h``.  Pure: ``state`` is not
        changed, so a refused step leaves the actuator as it was.  Raises
        ``ValueError`` if ``t`` is not after the last communication point
        the delay line knows (a master going back in time without restoring
        the FMU state).
        """
        if self.held:  # the common case, kept short: one held value
            target = self.saturate(command)
            return [(h, target, 0.0)], ActuatorState(target)
        if not self.delay:
            pieces, history = [(h, command)], ()
        else:
            pieces, history = self._delayed(state.history, t, h, command)
        segments: list[Segment] = []
        a = state.position
        limit, rate = self.limit, self.rate
        for duration, target in pieces:
            if limit:  # saturate(), inline
                target = min(max(target, -limit), limit)
            if not rate:
                segments.append((duration, target, 0.0))
                a = target
                continue
            gap = target - a
            if abs(gap) > rate * duration:  # ramps over the whole piece
                slope = math.copysign(rate, gap)
                segments.append((duration, a, slope))
                a = a + math.copysign(rate * duration, gap)
            else:  # reaches the target inside the piece, then holds it
                ramp = min(abs(gap) / rate, duration)  # min: rounding of the quotient
                if ramp > 0.0:
                    segments.append((ramp, a, math.copysign(rate, gap)))
                if duration - ramp > 0.0:
                    segments.append((duration - ramp, target, 0.0))
                a = target
        return segments, ActuatorState(a, history)

    def _delayed(self, history: tuple[tuple[float, float], ...], t: float, h: float,
                 command: float) -> tuple[list[tuple[float, float]], tuple[tuple[float, float], ...]]:
        """Pieces ``(duration, delayed command)`` of ``[t, t + h]`` and the pruned history."""
        if history and t <= history[-1][0]:
            raise ValueError(f"communication point t = {t!r} s is not after the last one, "
                             f"{history[-1][0]!r} s, that the delay line holds")
        history = (*history, (t, command))
        delay = self.delay
        tol = SWITCH_TOLERANCE * h + 16.0 * math.ulp(abs(t) + h + delay)
        start, end = t + tol, t + h - tol
        current = 0.0  # the command before the first one given
        switches: list[tuple[float, float]] = []
        keep = 0  # index of the entry in effect at t + h
        for j, (t_j, u_j) in enumerate(history):
            switch = t_j + delay
            if switch <= start:
                current = u_j
            elif switch < end:
                switches.append((switch, u_j))
            if switch < end:
                keep = j
        pieces = []
        begin = t
        for switch, u_j in switches:
            pieces.append((switch - begin, current))
            begin, current = switch, u_j
        pieces.append((h if not switches else t + h - begin, current))
        return pieces, history[keep:]


def mean_output(segments: list[Segment]) -> float:
    """Time average of the output over the segments: ``sum d (a0 + s d / 2) / sum d`` [rad/s^2]
    (a single held value exactly, not to rounding)."""
    if len(segments) == 1 and not segments[0][2]:
        return segments[0][1]
    total = sum(d for d, _, _ in segments)
    return sum(d * (a0 + 0.5 * s * d) for d, a0, s in segments) / total


def path_between(start: float, end: float, h: float, rate: float = 0.0) -> list[Segment]:
    """The output over a step of length ``h`` [s] of which only the ends are known, ``a(t) = start``
    and ``a(t + h) = end`` [rad/s^2] (an actuator measured at the communication points).

    With a rate limit ``rate`` [rad/s^3] the ideal rate-limited actuator's path between them:
    a ramp at ``+-rate`` that reaches ``end`` and holds it, or, if ``|end - start| > rate h``
    (faster than that actuator can move), a straight line over the step.  Without one
    (``rate = 0``), ``end`` held over the step: a position-limited or delayed actuator
    switches at the communication points, where its new value is the end one.  Both are
    exact for the actuator of this module with whole-step delays (and the rate limit known).
    """
    if not rate:
        return [(h, end, 0.0)]
    gap = end - start
    ramp = abs(gap) / rate
    if ramp >= h * (1.0 - SWITCH_TOLERANCE):  # a whole-step ramp (to rounding), or faster
        return [(h, start, gap / h)]
    segments = [(ramp, start, math.copysign(rate, gap))] if ramp > 0.0 else []
    return segments + [(h - ramp, end, 0.0)]
