"""Lyapunov matrix of the MRAC law.

``P`` is the symmetric positive-definite solution of

    A_m^T P + P A_m = -Q

for a Hurwitz ``A_m`` (here ``Q = I``).  With the tracking error
``e = x - x_m`` and ``V = e^T P e + tr(W~^T Gamma^-1 W~)``, the adaptive law
``W_dot = Gamma Phi(x) e^T P B`` gives ``V_dot = -e^T Q e``.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import solve_continuous_lyapunov


def lyapunov_matrix(a_m: np.ndarray, q: np.ndarray | None = None) -> np.ndarray:
    """Solve ``A_m^T P + P A_m = -Q`` (``Q = I`` by default) for ``P``."""
    if q is None:
        q = np.eye(a_m.shape[0])
    if np.any(np.linalg.eigvals(a_m).real >= 0.0):
        raise ValueError("A_m is not Hurwitz: the reference model is not stable")
    # scipy solves A X + X A^H = Q; with A = A_m^T this is A_m^T P + P A_m = -Q.
    p = solve_continuous_lyapunov(a_m.T, -q)
    return 0.5 * (p + p.T)
