"""Fixed regressors ``Phi(x)`` for classic MRAC.

A basis maps the measured state ``(phi [rad], p [rad/s])`` to feature draws:
an array of shape ``(draws, size)``.  Deterministic bases return one row; the
stochastic deep features of S-DMRAC return ``N`` rows (one per draw) through
the same interface, so the controller has one code path for every mode.
"""
from __future__ import annotations

import numpy as np

from fmu_common.regressor import wing_rock_regressor


class WingRockBasis:
    """Oracle regressor ``[1, phi, p, |phi| p, |p| p, phi^3]`` that knows the structure of ``Delta``."""

    size = 6
    draws = 1

    def features(self, phi: float, p: float) -> np.ndarray:
        return np.array([wing_rock_regressor(phi, p)])


class RBFBasis:
    """Gaussian RBF grid plus a constant feature: a structure-free regressor.

    ``n x n`` centres on ``[-phi_max, phi_max] x [-p_max, p_max]``; the width
    along each axis equals the grid spacing:

        phi_j(x) = exp(-((phi - c_phi_j) / s_phi)^2 / 2 - ((p - c_p_j) / s_p)^2 / 2),

    and the last feature is 1 (the bias).
    """

    draws = 1

    def __init__(self, n: int, phi_max: float, p_max: float) -> None:
        cp, cq = np.meshgrid(np.linspace(-phi_max, phi_max, n), np.linspace(-p_max, p_max, n),
                             indexing="ij")
        self.c_phi = cp.ravel()
        self.c_p = cq.ravel()
        self.inv_s_phi = (n - 1) / (2.0 * phi_max)
        self.inv_s_p = (n - 1) / (2.0 * p_max)
        self.size = n * n + 1
        self._out = np.ones((1, self.size))

    def features(self, phi: float, p: float) -> np.ndarray:
        a = (phi - self.c_phi) * self.inv_s_phi
        b = (p - self.c_p) * self.inv_s_p
        out = self._out.copy()
        out[0, :-1] = np.exp(-0.5 * (a * a + b * b))
        return out
