"""Second-order reference model, integrated exactly over each communication step.

    x_m_dot = A_m x_m + B_m r,    A_m = [[0, 1], [-wn^2, -2 zeta wn]],  B_m = [0, wn^2]^T

with ``x_m = (phi_m [rad], p_m [rad/s])``, natural frequency ``wn`` [rad/s],
damping ``zeta`` [-] and command ``r`` [rad].  The DC gain from ``r`` to
``phi_m`` is 1.  With ``r`` held over a step of length ``h`` (zero-order hold)
the exact solution is

    x_m(t + h) = A_d x_m(t) + B_d r,   A_d = e^{A_m h},  B_d = int_0^h e^{A_m s} ds B_m,

both read off the matrix exponential of the augmented matrix
``[[A_m, B_m], [0, 0]] h`` (Van Loan).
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


class ReferenceModel:
    """State ``x_m`` of the reference model and its exact stepping."""

    def __init__(self, omega_n: float, zeta: float) -> None:
        self.a_m, self.b_m = reference_matrices(omega_n, zeta)
        self.x_m = np.zeros(2)
        self._cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def propagate(self, x_m: np.ndarray, r: float, h: float) -> np.ndarray:
        """``x_m(t + h)`` from ``x_m(t)`` with ``r`` held constant (does not change the model)."""
        mats = self._cache.get(h)
        if mats is None:
            if len(self._cache) > 16:  # variable step sizes: keep the cache small
                self._cache.clear()
            mats = self._cache[h] = discretize(self.a_m, self.b_m, h)
        a_d, b_d = mats
        return a_d @ x_m + b_d * r

    def step(self, r: float, h: float) -> None:
        """Advance ``x_m`` from ``t`` to ``t + h`` with ``r`` held constant."""
        self.x_m = self.propagate(self.x_m, r, h)
