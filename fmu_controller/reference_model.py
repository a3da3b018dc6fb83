"""Second-order reference model, integrated exactly over each communication step.

    x_m_dot = A_m x_m + B_m r,    A_m = [[0, 1], [-wn^2, -2 zeta wn]],  B_m = [0, wn^2]^T

with ``x_m = (phi_m [rad], p_m [rad/s])``, natural frequency ``wn`` [rad/s],
damping ``zeta`` [-] and command ``r`` [rad].  The DC gain from ``r`` to
``phi_m`` is 1.  With ``r`` held over a step of length ``h`` (zero-order hold)
the exact solution is

    x_m(t + h) = A_d x_m(t) + B_d r,   A_d = e^{A_m h},  B_d = int_0^h e^{A_m s} ds B_m,

both read off the matrix exponential of the augmented matrix
``[[A_m, B_m], [0, 0]] h`` (Van Loan).

With pseudo-control hedging (:mod:`fmu_controller.hedging`) the reference
model is moved back by the hedge ``nu_h`` [rad/s^2], the part of the command
the actuator does not deliver:

    x_m_dot = A_m x_m + B_m r - B nu_h,   B = [0, 1]^T.

Over a step the actuator's output, and so the hedge, is piecewise linear in
time (held values, and ramps of a rate limit): on a piece of length ``d``,
``nu_h(s) = n0 + n1 s``.  Each piece is integrated exactly from the
exponential of the augmented matrix

    M = [[A_m, B_m, -B, 0],      state (x_m, r, nu_h, n1):
         [0,   0,    0, 0],      r' = 0, nu_h' = n1, n1' = 0,
         [0,   0,    0, 1],
         [0,   0,    0, 0]],

    x_m(t + d) = Phi x_m(t) + G_r r + G_0 n0 + G_1 n1,   [Phi, G_r, G_0, G_1] = (e^{M d})[:2, :],

so a hedge that is constant, a ramp, or a ramp then constant is followed
without any discretisation error (checked against ``solve_ivp`` and a
closed-form step response in ``tests/test_hedging.py``).  A step whose hedge
is exactly zero takes the unhedged path above, bit for bit.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import expm


def reference_matrices(omega_n: float, zeta: float) -> tuple[np.ndarray, np.ndarray]:
    """``(A_m, B_m)`` of the second-order reference model."""
    a_m = np.array([[0.0, 1.0], [-omega_n ** 2, -2.0 * zeta * omega_n]])
    b_m = np.array([0.0, omega_n ** 2])
    return a_m, b_m


def discretize(a: np.ndarray, b: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation ``(A_d, B_d)`` of ``x_dot = A x + b u`` over ``h`` seconds."""
    n = a.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = a
    aug[:n, n] = b
    e = expm(aug * h)
    return e[:n, :n], e[:n, n]


def hedged_matrices(a: np.ndarray, b_r: np.ndarray,
                    d: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(Phi, G_r, G_0, G_1)`` of the hedged reference model over ``d`` seconds (module docstring)."""
    m = np.zeros((5, 5))
    m[:2, :2] = a
    m[:2, 2] = b_r
    m[1, 3] = -1.0  # - B nu_h, B = [0, 1]^T
    m[3, 4] = 1.0
    e = expm(m * d)
    return e[:2, :2], e[:2, 2], e[:2, 3], e[:2, 4]


class ReferenceModel:
    """State ``x_m`` of the reference model and its exact stepping."""

    def __init__(self, omega_n: float, zeta: float) -> None:
        self.a_m, self.b_m = reference_matrices(omega_n, zeta)
        self.x_m = np.zeros(2)
        self._cache: dict[float, tuple[float, ...]] = {}  # h -> a_d (row-major), b_d
        self._hedged: dict[float, tuple[np.ndarray, ...]] = {}

    def propagate(self, x_m: np.ndarray, r: float, h: float) -> np.ndarray:
        """``x_m(t + h)`` from ``x_m(t)`` with ``r`` held constant (does not change the model)."""
        mats = self._cache.get(h)
        if mats is None:
            if len(self._cache) > 16:  # variable step sizes: keep the cache small
                self._cache.clear()
            a_d, b_d = discretize(self.a_m, self.b_m, h)
            mats = self._cache[h] = (*a_d.ravel().tolist(), *b_d.tolist())
        # a_d x_m + b_d r in floats: a 2x2 product through numpy costs several times more
        a00, a01, a10, a11, b0, b1 = mats
        x0, x1 = x_m.tolist()
        return np.array([(a00 * x0 + a01 * x1) + b0 * r, (a10 * x0 + a11 * x1) + b1 * r])

    def propagate_hedged(self, x_m: np.ndarray, r: float,
                         pieces: list[tuple[float, float, float]]) -> np.ndarray:
        """``x_m`` at the end of ``pieces`` ``(d [s], n0 [rad/s^2], n1 [rad/s^3])``, over each of
        which the hedge is ``nu_h(s) = n0 + n1 s`` and ``r`` is held (see the module docstring)."""
        for d, n0, n1 in pieces:
            mats = self._hedged.get(d)
            if mats is None:
                if len(self._hedged) > 64:  # ramp pieces have many lengths: keep the cache small
                    self._hedged.clear()
                mats = self._hedged[d] = hedged_matrices(self.a_m, self.b_m, d)
            phi, g_r, g_0, g_1 = mats
            x_m = phi @ x_m + g_r * r + g_0 * n0 + g_1 * n1
        return x_m

    def step(self, r: float, h: float) -> None:
        """Advance ``x_m`` from ``t`` to ``t + h`` with ``r`` held constant."""
        self.x_m = self.propagate(self.x_m, r, h)
