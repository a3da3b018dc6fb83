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

The pairs are drawn ahead in blocks of :data:`BLOCK` (one numpy call per block
instead of one per step: numpy's per-call cost is most of a draw); a block of
``2 n`` normals is the same sequence as ``n`` draws of a pair, and the
generator's state an FMU state holds is the one after the pairs handed out
so far, as if they had been drawn one at a time.
"""
from __future__ import annotations

from typing import Any

import numpy as np

#: Pairs drawn ahead per numpy call.
BLOCK = 128


class SensorNoise:
    """The noise sequence of one run: the current pair ``z`` and the generator that draws the next."""

    def __init__(self, std_phi: float, std_p: float, seed: int) -> None:
        self.std_phi, self.std_p = std_phi, std_p
        self.enabled = std_phi > 0.0 or std_p > 0.0
        self._rng = np.random.default_rng(seed) if self.enabled else None
        # Pairs drawn ahead, how many of them are handed out, and the generator's state
        # before they were drawn (None: nothing drawn ahead, the generator's state is current).
        self._ahead: list[tuple[float, float]] = []
        self._used = 0
        self._origin: dict[str, Any] | None = None
        self.z = (0.0, 0.0)
        self.advance()

    def advance(self) -> None:
        """Draw the pair for the next communication point (nothing without noise)."""
        if self.enabled:
            used = self._used
            if used == len(self._ahead):
                self._origin = self._rng.bit_generator.state
                flat = iter(self._rng.standard_normal(2 * BLOCK).tolist())
                self._ahead, used = list(zip(flat, flat)), 0
            self.z = self._ahead[used]
            self._used = used + 1

    def measure(self, phi: float, p: float) -> tuple[float, float]:
        """The measured ``(phi, p)`` at the current communication point."""
        if not self.enabled:
            return phi, p
        return phi + self.std_phi * self.z[0], p + self.std_p * self.z[1]

    def state(self) -> dict[str, Any]:
        """The current pair and the generator's state after the pairs handed out, for an FMU state."""
        return {"z": list(self.z), "rng": None if self._rng is None else self._generator_state()}

    def _generator_state(self) -> dict[str, Any]:
        if self._origin is None:
            return self._rng.bit_generator.state
        replay = np.random.default_rng()
        replay.bit_generator.state = self._origin
        replay.standard_normal(2 * self._used)
        return replay.bit_generator.state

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
            self._ahead, self._used, self._origin = [], 0, None
        self.z = z
