"""Budgeted training buffer with the kernel independence test (Chowdhary et al. 2013).

Points ``x = (phi [rad], p [rad/s])`` are compared through the RBF kernel

    k(x, x') = exp(-|x - x'|^2 / (2 w^2))          (w = kernel_width, so k(x, x) = 1)

For the stored points ``X = {x_1 .. x_M}`` with kernel matrix ``K_jl = k(x_j, x_l)``,
the novelty of a new point ``x`` is the residual of its projection onto the span
of the stored points in the kernel's feature space (the posterior variance of
a GP conditioned on ``X``):

    gamma(x) = k(x, x) - k_x^T (K + j I)^-1 k_x,    k_x = [k(x_1, x) .. k(x_M, x)]^T

with a small jitter ``j`` for conditioning.  ``x`` is admitted when
``gamma(x) > eps_tol``.  ``(K + j I)^-1`` is maintained incrementally, so a test
costs ``O(M^2)`` and an insertion or deletion ``O(M^2)``:

- insertion (Schur complement), ``a = K^-1 k_x``, ``g = 1 + j - k_x^T a``:
  ``K'^-1 = [[K^-1 + a a^T / g, -a / g], [-a^T / g, 1 / g]]``;
- deletion of point ``m`` with ``K^-1 = [[A, b], [b^T, d]]`` (``m`` last):
  ``K_{-m}^-1 = A - b b^T / d``.

Most steps are rejected in ``O(M)``: conditioning on more points never
increases the residual, so the novelty with respect to all stored points is at
most the novelty with respect to the nearest one,
``gamma(x) <= 1 + j - max_m k(x_m, x)^2 / (1 + j)``; when that bound is already
``<= eps_tol`` the quadratic form is skipped (an exact shortcut, not an
approximation).

Replacement when full (``M = p_max``): the new point is tentatively added and
then the point with the smallest leave-one-out novelty ``1 / (K^-1)_mm`` (the
point best explained by all the others) is removed, which may be the new
point itself.  This keeps the stored set as spread out as the kernel measures
it (the budgeted sparse-GP rule of Csato & Opper 2002, used in Chowdhary's
budgeted GP-MRAC), so the buffer follows the visited state space instead of
its recent history, unlike a FIFO.

Samples that are not admitted are not lost (``merge``).  A sample ``(x, y)``
whose nearest stored point ``x_m`` alone explains it (the ``O(M)`` test
above) is merged into that point's data ``(xd_m, y_m)``, where the training
uses it:

- ``merge = "mean"``: ``(xd_m, y_m)`` is the mean of every sample merged into
  ``x_m`` (with the admitted one).  For targets measured with noise on a
  time-invariant ``Delta`` this averages the noise down by ``sqrt(n)``; as
  ``Delta`` is close to linear over the ``0.32 kernel_width`` a sample lies
  from ``x_m``, the mean target at the mean state is unbiased to first
  order;
- ``merge = "none"``: each point keeps its admitted sample.

``x`` (the kernel's points, which decide admission) never moves; ``data_x``
is where the targets ``y`` apply.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from fmu_common.state_schema import Schema, integer, like, record

from . import kernel

#: Diagonal jitter ``j`` added to the kernel matrix, relative to ``k(x, x) = 1``.
JITTER = 1e-8

#: How samples that are not admitted update their nearest point (module docstring).
MERGES = ("none", "mean")


class KernelBuffer:
    """At most ``p_max`` points with targets, admitted by the kernel independence test."""

    def __init__(self, p_max: int, eps_tol: float, kernel_width: float, dim: int = 2,
                 merge: str = "none") -> None:
        if merge not in MERGES:
            raise ValueError(f"merge must be one of {', '.join(MERGES)}, got {merge!r}")
        if p_max < 1:
            raise ValueError(f"p_max must be >= 1, got {p_max}")
        if kernel_width <= 0.0:
            raise ValueError(f"kernel_width must be > 0, got {kernel_width}")
        self.p_max = p_max
        self.eps_tol = float(eps_tol)
        self.kernel_width = float(kernel_width)
        self.merge = merge
        self._inv_2w2 = 1.0 / (2.0 * kernel_width ** 2)
        self._diag = 1.0 + JITTER
        self.size = 0
        self._x = np.zeros((p_max + 1, dim))  # one spare row for the tentative point
        self._y = np.zeros(p_max + 1)
        self._xd = np.zeros((p_max + 1, dim))  # where each point's target applies
        self._n = np.zeros(p_max + 1)  # samples merged into each point
        self._kinv = np.zeros((p_max + 1, p_max + 1))
        self._diff = np.zeros((p_max + 1, dim))  # work arrays of the kernel vector
        self._kx_work = np.zeros(p_max + 1)
        # the kernel vector and the merge into the nearest point in C (kernel.RbfRow and
        # kernel.NearestMerge; the numpy lines of _kx and offer are their reference)
        self._rbf = self._merge_nearest = None
        if dim == 2 and kernel.available():
            self._rbf = kernel.RbfRow(self._x, self._kx_work, self._inv_2w2)
            self._merge_nearest = kernel.NearestMerge(
                self._x, self._xd, self._y, self._n, self._kx_work, self._inv_2w2, self._diag,
                self.eps_tol, merge == "mean")

    # ------------------------------------------------------------------ views
    @property
    def x(self) -> np.ndarray:
        """Stored points, ``(M, dim)`` (a view)."""
        return self._x[:self.size]

    @property
    def y(self) -> np.ndarray:
        """Stored targets, ``(M,)`` (a view)."""
        return self._y[:self.size]

    @property
    def data_x(self) -> np.ndarray:
        """Where the targets apply, ``(M, dim)`` (a view; ``x`` unless samples were merged)."""
        return self._xd[:self.size]

    @property
    def merged(self) -> np.ndarray:
        """Number of samples behind each stored target, ``(M,)`` (a view)."""
        return self._n[:self.size]

    @property
    def kinv(self) -> np.ndarray:
        """``(K + j I)^-1`` of the stored points, ``(M, M)`` (a view)."""
        return self._kinv[:self.size, :self.size]

    def kernel(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``k(a_i, b_l)`` for point sets ``a`` ``(n, dim)`` and ``b`` ``(m, dim)``: ``(n, m)``."""
        d2 = ((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=-1)
        return np.exp(-d2 * self._inv_2w2)

    def kernel_matrix(self) -> np.ndarray:
        """``K + j I`` of the stored points, computed directly (for checks)."""
        return self.kernel(self.x, self.x) + JITTER * np.eye(self.size)

    # ------------------------------------------------------------------ test and update
    def novelty(self, x: np.ndarray) -> float:
        """``gamma(x)`` of the module docstring (``1 + j`` for an empty buffer)."""
        if self.size == 0:
            return self._diag
        kx = self._kx(x)
        return self._diag - float(kx @ (self.kinv @ kx))

    def offer(self, x: np.ndarray, y: float) -> bool:
        """Admit ``(x, y)`` if ``gamma(x) > eps_tol`` (replacing a point when full); True if stored."""
        m = self.size
        if m == 0:
            self._store(0, x, y)
            self._kinv[0, 0] = 1.0 / self._diag
            self.size = 1
            return True
        if self._merge_nearest is not None:
            x0, x1 = x.tolist()
            if self._merge_nearest(m, x0, x1, y) >= 0:
                return False  # already explained by its nearest neighbour alone: merged
            kx = self._kx_work[:m]
        else:
            kx = self._kx(x)
            nearest = int(kx.argmax())
            k = float(kx[nearest])
            if self._diag - k * k / self._diag <= self.eps_tol:
                self._merge(nearest, x, y)  # already explained by its nearest neighbour alone
                return False
        a = self.kinv @ kx
        g = self._diag - float(kx @ a)
        if g <= self.eps_tol:
            return False
        kinv = self._kinv
        kinv[:m, :m] += np.outer(a, a) / g
        kinv[:m, m] = -a / g
        kinv[m, :m] = -a / g
        kinv[m, m] = 1.0 / g
        self._store(m, x, y)
        self.size = m + 1
        if self.size <= self.p_max:
            return True
        worst = int(np.argmin(1.0 / np.diag(self.kinv)))
        self._remove(worst)
        return worst != m

    def _store(self, j: int, x: np.ndarray, y: float) -> None:
        self._x[j] = self._xd[j] = x
        self._y[j] = y
        self._n[j] = 1.0

    def _merge(self, j: int, x: np.ndarray, y: float) -> None:
        """Fold the sample ``(x, y)`` into point ``j``'s data (module docstring)."""
        if self.merge == "mean":  # in Python floats: the same IEEE arithmetic as numpy's
            n = float(self._n[j]) + 1.0
            self._n[j] = n
            xd = self._xd[j]
            xd[:] = [old + (new - old) / n for old, new in zip(xd.tolist(), x.tolist())]
            old = float(self._y[j])
            self._y[j] = old + (y - old) / n

    def _kx(self, x: np.ndarray) -> np.ndarray:
        """``k(x_m, x)`` of the stored points, ``(M,)`` (a work array, overwritten by the next
        call): ``exp(-|x_m - x|^2 / (2 w^2))``."""
        m = self.size
        if self._rbf is not None:
            x0, x1 = x.tolist()
            self._rbf(m, x0, x1)
            return self._kx_work[:m]
        d = np.subtract(self._x[:m], x, out=self._diff[:m])
        np.multiply(d, d, out=d)
        kx = self._kx_work[:m]
        if d.shape[1] == 2:  # the sum of two columns (exactly what the axis-1 sum adds)
            np.add(d[:, 0], d[:, 1], out=kx)
        else:
            np.add.reduce(d, axis=1, out=kx)
        kx *= -self._inv_2w2
        return np.exp(kx, out=kx)

    def _remove(self, j: int) -> None:
        """Delete point ``j``: move the last point into its slot, then drop the last row."""
        last = self.size - 1
        kinv = self._kinv
        if j != last:
            for arr in (self._x, self._y, self._xd, self._n):
                arr[[j, last]] = arr[[last, j]]
            kinv[[j, last], :self.size] = kinv[[last, j], :self.size]
            kinv[:self.size, [j, last]] = kinv[:self.size, [last, j]]
        b = kinv[:last, last].copy()
        d = kinv[last, last]
        kinv[:last, :last] -= np.outer(b, b) / d
        kinv[last, :self.size] = 0.0
        kinv[:self.size, last] = 0.0
        for arr in (self._x, self._y, self._xd, self._n):
            arr[last] = 0.0
        self.size = last

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict[str, Any]:
        """A copy of everything that determines the buffer's future behaviour."""
        return {"size": self.size, "x": self._x.copy(), "y": self._y.copy(),
                "kinv": self._kinv.copy(), "data_x": self._xd.copy(), "merged": self._n.copy()}

    def state_schema(self) -> Schema:
        """What :meth:`set_state` accepts (:mod:`fmu_common.state_schema`): this buffer's shapes."""
        fields = {key: like(value) for key, value in self.get_state().items()}
        return record({**fields, "size": integer(0, self.p_max)})

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`get_state` result of a buffer with the same ``p_max``."""
        if state["x"].shape != self._x.shape:
            raise ValueError(f"buffer state for p_max = {state['x'].shape[0] - 1}, "
                             f"this buffer has p_max = {self.p_max}")
        self.size = int(state["size"])
        self._x[...] = state["x"]
        self._y[...] = state["y"]
        self._kinv[...] = state["kinv"]
        self._xd[...] = state["data_x"]
        self._n[...] = state["merged"]
