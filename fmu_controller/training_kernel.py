"""The training step in C (``native/training.c``): loss, gradient and Adam of a round.

:class:`TrainingKernel` computes what
:meth:`fmu_controller.network.FeatureNetwork.loss_and_gradient` and
:meth:`fmu_controller.training_round.Adam.step` compute, for the same flat
parameter vector ``theta``, the same noise (passed in: :mod:`fmu_controller.normals` draws it) and the
same loss weights: Bayes by Backprop with the local reparameterisation and the
closed-form KL term for ``sdmrac``, mean squared error plus L2 for ``dmrac``,
``tanh`` or ``relu``, float32 or float64.  The numpy code stays the reference
implementation; the tests compare the two (losses and gradients within about
1e-6 relative in float32, 1e-13 in float64).

The kernel takes over a round where :func:`fmu_controller.kernel.available`
(the library is there and ``SDMRAC_KERNEL=numpy`` is not set); a step whose
parameters leave the kernel's range (a ``rho`` so negative that ``exp(rho)``
is not a normal number, or not a number) is computed by the reference code.
"""
from __future__ import annotations

import ctypes
import functools
from typing import Any

import numpy as np

from . import kernel
from .network import FeatureNetwork, Objective

#: Layers of ``native/training.c`` (``TRAIN_MAX_LAYERS``).
MAX_LAYERS = 16
_SUFFIX = {np.dtype(np.float32): "f32", np.dtype(np.float64): "f64"}
_P = ctypes.c_void_p


@functools.lru_cache(maxsize=None)
def _functions(suffix: str) -> tuple[Any, Any, Any]:
    gradient = kernel.function(f"sdmrac_train_gradient_{suffix}", ctypes.c_int, _P, ctypes.c_int,
                               ctypes.c_int, ctypes.c_int, _P, _P, ctypes.c_int, _P, _P, _P, _P,
                               _P, _P)
    adam = kernel.function(f"sdmrac_adam_step_{suffix}", None, ctypes.c_long, _P, _P, _P, _P,
                           ctypes.c_long, ctypes.c_double)
    work_size = kernel.function("sdmrac_train_work_size", ctypes.c_long, _P, ctypes.c_int,
                                ctypes.c_int, ctypes.c_int)
    return gradient, adam, work_size


class _Addresses:
    """The data address of each array passed again and again (``.ctypes.data`` costs about
    1 us, ten of them a step); an array is kept while it is known, so its ``id`` is not reused."""

    def __init__(self) -> None:
        self._of: dict[int, tuple[np.ndarray, int]] = {}

    def __call__(self, a: np.ndarray) -> int:
        known = self._of.get(id(a))
        if known is not None and known[0] is a:
            return known[1]
        address = a.ctypes.data
        self._of[id(a)] = (a, address)
        return address


class TrainingKernel:
    """Loss, gradient and Adam step of one network in C (module docstring).

    :meth:`create` returns ``None`` where the reference implementation is to be used.
    """

    def __init__(self, net: FeatureNetwork) -> None:
        self.net = net
        self._gradient, self._adam, self._work_size = _functions(_SUFFIX[net.dtype])
        self._widths = np.array(net.arch.widths, dtype=np.intc)
        self._layers = len(self._widths) - 1
        self._bayesian = int(net.arch.bayesian)
        self._relu = int(net.arch.activation == "relu")
        self._weights = np.zeros(4)
        self._weights[3] = net.prior_sigma
        self._loss = ctypes.c_double()
        self._work = np.empty(0, net.dtype)
        self._batch = -1
        self._at = _Addresses()  # a round passes the same arrays at every step

    @classmethod
    def create(cls, net: FeatureNetwork) -> "TrainingKernel | None":
        if (not kernel.available() or net.dtype not in _SUFFIX
                or len(net.arch.widths) - 1 > MAX_LAYERS
                or net.arch.activation not in ("tanh", "relu")):
            return None
        return cls(net)

    def loss_and_gradient(self, x: np.ndarray, y: np.ndarray, noise: np.ndarray,
                          noises: list[np.ndarray], objective: Objective) -> float:
        """:meth:`FeatureNetwork.loss_and_gradient` of ``net`` on ``(x, y)``, gradient into
        ``net.grad``: ``x`` ``(B, 2)``, ``y`` ``(B,)`` contiguous in the network's dtype, and
        the noise both as the one buffer ``noise`` (layer after layer, ``(B, n_l)`` each) and
        as its per-layer views ``noises`` (for the reference path)."""
        net, batch = self.net, y.shape[0]
        if batch != self._batch:
            size = self._work_size(self._widths.ctypes.data, self._layers, self._bayesian, batch)
            self._work, self._batch = np.empty(size, net.dtype), batch
        w = self._weights
        w[0], w[1], w[2] = objective.nll_scale, objective.kl_scale, objective.l2_weight
        at = self._at
        status = self._gradient(at(self._widths), self._layers, self._bayesian, self._relu,
                                at(net.theta), at(net.grad), batch, at(x), at(y), at(noise),
                                at(w), at(self._work), ctypes.byref(self._loss))
        if status == 1:  # parameters outside the kernel's range: the reference decides
            return net.loss_and_gradient(x, y, noises, objective)
        if status:
            raise ValueError(f"the training kernel rejected {net.arch.describe()}")
        return self._loss.value

    def adam_step(self, optimizer: Any) -> None:
        """``optimizer.step(net.theta, net.grad)`` (an :class:`~fmu_controller.training_round.Adam`
        of the network's size and dtype)."""
        net = self.net
        if optimizer.exp_avg.dtype != net.dtype or optimizer.exp_avg.size != net.size:
            raise ValueError(f"the optimizer has {optimizer.exp_avg.size} {optimizer.exp_avg.dtype}"
                             f" moments, the network {net.size} {net.dtype} parameters")
        optimizer.step_count += 1
        at = self._at
        self._adam(net.size, at(net.theta), at(net.grad), at(optimizer.exp_avg),
                   at(optimizer.exp_avg_sq), optimizer.step_count, optimizer.learning_rate)
