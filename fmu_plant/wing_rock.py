"""Wing-rock roll dynamics, free of any FMI code.

State ``x = (phi, p)``: roll angle ``phi`` [rad] and roll rate ``p`` [rad/s].
Input ``delta_a`` [rad/s^2]: the aileron command expressed as the roll
acceleration it produces (unit control effectiveness, as in the paper).

    phi_dot = p
    p_dot   = delta_a + Delta(x)
    Delta(x) = W0 + W1 phi + W2 p + W3 |phi| p + W4 |p| p + W5 phi^3   [rad/s^2]
               + U_sin sin(2 phi) cos(p) + U_bump exp(-((phi - 0.5)^2 + p^2) / (2 * 0.3^2))

The last line is an optional matched uncertainty *outside* the wing-rock
basis (off by default, ``U_sin = U_bump = 0``): a smooth periodic term and a
Gaussian bump centred at ``(phi, p) = (0.5 rad, 0)`` of width 0.3 (in rad and
rad/s alike), neither of which the oracle regressor ``[1, phi, p, |phi| p,
|p| p, phi^3]`` can represent.  ``U_sin`` and ``U_bump`` are in rad/s^2.  It
is passed as two more entries of the weight tuple, ``W = (W0..W5, U_sin,
U_bump)``; with six weights the arithmetic is the paper's, bit for bit.

``Delta`` is continuous but its partial derivatives jump on ``phi = 0``
(``|phi| p``) and its second derivatives jump on ``p = 0`` (``|p| p``).  A
fixed-step Runge-Kutta method loses order on a step that crosses such a kink,
so :func:`integrate` splits every RK4 substep at the crossing (located by a
few secant iterations on the RK4 dense interpolant of that substep), which
keeps fourth order on every smooth piece.
"""
from __future__ import annotations

import math

#: True uncertainty weights of the paper (Sec. "S-DMRAC evaluation: Wing-Rock System").
PAPER_WEIGHTS: tuple[float, float, float, float, float, float] = (
    1.0, 0.2314, 0.6918, -0.6245, 0.1, 0.214)

#: Default initial state of the paper: 1 deg and 1 deg/s, in rad and rad/s.
PAPER_X0: tuple[float, float] = (math.radians(1.0), math.radians(1.0))

#: Centre ``(phi [rad], p [rad/s])`` and width of the bump of the extra (non-wing-rock) term.
BUMP_CENTRE: tuple[float, float] = (0.5, 0.0)
BUMP_WIDTH = 0.3

#: Default largest internal RK4 step [s]; see tests/test_plant_accuracy.py.
DEFAULT_MAX_STEP = 5e-3

#: Validity bound of the model: |phi| beyond this is outside any physical roll
#: range the polynomial model was fitted for [rad] (~ 573 deg, ten half turns
#: keep the model usable for aggressive tests but stop runaway divergence).
PHI_LIMIT = 10.0
#: Validity bound on the roll rate [rad/s].
P_LIMIT = 100.0


def uncertainty(W: tuple[float, ...], phi: float, p: float) -> float:
    """``Delta(x) = W . Phi(x)`` [rad/s^2] for weights ``W`` at ``(phi, p)``, with ``Phi`` the
    regressor of :mod:`fmu_common.regressor`.

    Written out term by term rather than as a dot product with the regressor: this order
    of operations is the one every recorded run used, and a dot product differs in the
    last bit for about 4 states in 10, which would change every run (the tests tie the two
    to 1e-14).  It is also the plant's inner loop (four evaluations per RK4 substep).
    With eight entries, ``W[6:8] = (U_sin, U_bump)`` add :func:`extra_uncertainty`.
    """
    delta = (W[0] + W[1] * phi + W[2] * p + W[3] * abs(phi) * p
             + W[4] * abs(p) * p + W[5] * phi * phi * phi)
    if len(W) > 6:
        delta += extra_uncertainty(W[6], W[7], phi, p)
    return delta


def extra_uncertainty(U_sin: float, U_bump: float, phi: float, p: float) -> float:
    """The term outside the wing-rock basis [rad/s^2]:
    ``U_sin sin(2 phi) cos(p) + U_bump exp(-((phi - 0.5)^2 + p^2) / (2 * 0.3^2))``.

    Smooth in ``(phi, p)``, so RK4 keeps its order without any kink handling.
    """
    dphi, dp = phi - BUMP_CENTRE[0], p - BUMP_CENTRE[1]
    return (U_sin * math.sin(2.0 * phi) * math.cos(p)
            + U_bump * math.exp(-(dphi * dphi + dp * dp) / (2.0 * BUMP_WIDTH * BUMP_WIDTH)))


def derivative(W: tuple[float, ...], phi: float, p: float, delta_a: float) -> tuple[float, float]:
    """Right-hand side ``(phi_dot, p_dot)`` of the wing-rock model."""
    return p, delta_a + uncertainty(W, phi, p)


def _rk4(W, phi, p, u, dt, slope=0.0):
    """One RK4 step with input ``u + slope * tau``; returns the end state and the first and last stages."""
    if slope:
        u_mid, u_end = u + slope * (0.5 * dt), u + slope * dt
    else:
        u_mid = u_end = u
    k1 = derivative(W, phi, p, u)
    k2 = derivative(W, phi + 0.5 * dt * k1[0], p + 0.5 * dt * k1[1], u_mid)
    k3 = derivative(W, phi + 0.5 * dt * k2[0], p + 0.5 * dt * k2[1], u_mid)
    k4 = derivative(W, phi + dt * k3[0], p + dt * k3[1], u_end)
    phi1 = phi + dt / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
    p1 = p + dt / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
    return phi1, p1, k1, k4


def _hermite(y0, y1, f0, f1, dt, s):
    """Cubic Hermite interpolant at fraction ``s`` of a step (third-order dense output)."""
    h00 = (1 + 2 * s) * (1 - s) ** 2
    h10 = s * (1 - s) ** 2
    h01 = s * s * (3 - 2 * s)
    h11 = s * s * (s - 1)
    return h00 * y0 + h10 * dt * f0 + h01 * y1 + h11 * dt * f1


def _crossing_fraction(y0, y1, f0, f1, dt):
    """Fraction ``s`` in (0, 1) where the Hermite interpolant of one component crosses zero."""
    a, b = 0.0, 1.0
    ya, yb = y0, y1
    s = ya / (ya - yb)
    for _ in range(6):  # regula falsi (Illinois); converges in a few iterations
        ys = _hermite(y0, y1, f0, f1, dt, s)
        if ys == 0.0:
            break
        if (ys > 0) == (ya > 0):
            a, ya = s, ys
            yb *= 0.5
        else:
            b, yb = s, ys
            ya *= 0.5
        s = a + (b - a) * ya / (ya - yb)
    return min(max(s, 1e-9), 1.0 - 1e-9)


def _step_with_kinks(W, phi, p, u, slope, dt, depth=0):
    """RK4 step of length ``dt`` split at sign changes of ``phi`` or ``p``."""
    phi1, p1, k1, k4 = _rk4(W, phi, p, u, dt, slope)
    if depth < 3:
        fracs = []
        if (phi > 0.0) != (phi1 > 0.0) and phi != 0.0 and phi1 != 0.0:
            fracs.append(_crossing_fraction(phi, phi1, k1[0], k4[0], dt))
        if (p > 0.0) != (p1 > 0.0) and p != 0.0 and p1 != 0.0:
            fracs.append(_crossing_fraction(p, p1, k1[1], k4[1], dt))
        if fracs:
            s = min(fracs)
            phi_m, p_m = _step_with_kinks(W, phi, p, u, slope, s * dt, depth + 1)
            u_m = u + slope * (s * dt) if slope else u
            return _step_with_kinks(W, phi_m, p_m, u_m, slope, (1.0 - s) * dt, depth + 1)
    return phi1, p1


def integrate(W: tuple[float, ...], phi: float, p: float, delta_a: float,
              h: float, max_step: float = DEFAULT_MAX_STEP, slope: float = 0.0) -> tuple[float, float]:
    """Integrate the model over ``[t, t + h]`` with input ``delta_a + slope * (tau - t)``.

    ``delta_a`` [rad/s^2] is the input at ``t``, ``slope`` [rad/s^3] its rate
    (0: held constant, the zero-order hold; nonzero: a rate-limited ramp).
    RK4 evaluates the input at its stage times, so a linear input keeps
    fourth order.  Uses ``n = ceil(h / max_step)`` equal RK4 substeps, each split at the kinks
    of ``Delta`` (see the module docstring), so the accuracy depends on
    ``max_step`` only, not on the communication step ``h``.
    Returns the state ``(phi, p)`` at ``t + h``.

    With the paper's six weights the substeps are :func:`_rk4` and :func:`uncertainty`
    written out inline (the plant's inner loop: calls and tuples cost more than the
    arithmetic), with the same operations in the same order, so the same bits; a substep
    that crosses a kink is redone by :func:`_step_with_kinks`, which splits it.
    """
    n = max(1, math.ceil(h / max_step - 1e-9))
    dt = h / n
    if len(W) != 6:  # the extra terms: the general substep
        for j in range(n):
            u = delta_a + slope * (j * dt) if slope else delta_a
            phi, p = _step_with_kinks(W, phi, p, u, slope, dt)
        return phi, p
    w0, w1, w2, w3, w4, w5 = W
    half, sixth = 0.5 * dt, dt / 6.0
    u = u_mid = u_end = delta_a
    if slope:
        rise_mid, rise_end = slope * half, slope * dt
    for j in range(n):
        if slope:
            u = delta_a + slope * (j * dt)
            u_mid, u_end = u + rise_mid, u + rise_end
        # Stage k_i = (phi_dot, p_dot) = (q_i, a_i), as _rk4 computes it from derivative().
        a1 = u + (w0 + w1 * phi + w2 * p + w3 * abs(phi) * p + w4 * abs(p) * p + w5 * phi * phi * phi)
        x, q2 = phi + half * p, p + half * a1
        a2 = u_mid + (w0 + w1 * x + w2 * q2 + w3 * abs(x) * q2 + w4 * abs(q2) * q2 + w5 * x * x * x)
        x, q3 = phi + half * q2, p + half * a2
        a3 = u_mid + (w0 + w1 * x + w2 * q3 + w3 * abs(x) * q3 + w4 * abs(q3) * q3 + w5 * x * x * x)
        x, q4 = phi + dt * q3, p + dt * a3
        a4 = u_end + (w0 + w1 * x + w2 * q4 + w3 * abs(x) * q4 + w4 * abs(q4) * q4 + w5 * x * x * x)
        phi1 = phi + sixth * (p + 2.0 * q2 + 2.0 * q3 + q4)
        p1 = p + sixth * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        if (((phi > 0.0) != (phi1 > 0.0) and phi != 0.0 and phi1 != 0.0)
                or ((p > 0.0) != (p1 > 0.0) and p != 0.0 and p1 != 0.0)):
            phi, p = _step_with_kinks(W, phi, p, u, slope, dt)  # the kink test of its first call
        else:
            phi, p = phi1, p1
    return phi, p
