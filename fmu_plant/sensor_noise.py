"""Gaussian measurement noise on the plant's outputs ``(phi, p)``, free of any FMI code.

    phi_measured(t_k) = phi(t_k) + sigma_phi z_phi,k      [rad]
    p_measured(t_k)   = p(t_k)   + sigma_p   z_p,k        [rad/s]

with ``z_k = (z_phi,k, z_p,k)`` independent standard normal, one pair per
communication point ``t_k``: the pair for ``t_0`` at initialization, the pair
for ``t_k+1`` when the step to it is accepted.  A refused step draws nothing,
so a retried step sees the same noise as the first attempt would have.  The
pairs come from numpy's PCG64 seeded with ``seed`` and are drawn even when one
of the two deviations is 0, so for a given seed ``z`` is the same sequence
whatever the deviations (common random numbers across noise levels).
The deviations are per sample: the noise is white in discrete time, so a
smaller communication step gives more samples of the same deviation (a
wider noise band), not less noise.
"""
from __future__ import annotations

from typing import Any

import numpy as np


class SensorNoise:
    """The noise sequence of one run: the current pair ``z`` and the generator that draws the next."""

    def __init__(self, std_phi: float, std_p: float, seed: int) -> None:
        self.std_phi, self.std_p = std_phi, std_p
        self.enabled = std_phi > 0.0 or std_p > 0.0
        self._rng = np.random.default_rng(seed) if self.enabled else None
        self.z = (0.0, 0.0)
        self.advance()

    def advance(self) -> None:
        """Draw the pair for the next communication point (nothing without noise)."""
        if self.enabled:
            z_phi, z_p = self._rng.standard_normal(2)
            self.z = (float(z_phi), float(z_p))

    def measure(self, phi: float, p: float) -> tuple[float, float]:
        """The measured ``(phi, p)`` at the current communication point."""
        if not self.enabled:
            return phi, p
        return phi + self.std_phi * self.z[0], p + self.std_p * self.z[1]

    def state(self) -> dict[str, Any]:
        """The current pair and the generator's state, for an FMU state."""
        return {"z": list(self.z), "rng": None if self._rng is None else self._rng.bit_generator.state}

    def restore(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`state`; raises ``ValueError``/``TypeError``/``KeyError`` on a foreign state."""
        z = tuple(float(v) for v in state["z"])
        if len(z) != 2:
            raise ValueError("sensor noise state must hold 2 values")
        if (state["rng"] is None) == self.enabled:
            raise ValueError("sensor noise state does not match the noise parameters")
        if self.enabled:
            rng = np.random.default_rng()
            rng.bit_generator.state = state["rng"]
            self._rng = rng
        self.z = z
