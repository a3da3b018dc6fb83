"""The deep feature network of DMRAC / S-DMRAC: parameters, training gradient, inference.

Architecture (``config.hidden_layers() = (n_1, ..., n_L)``, ``k = config.features``)::

    x = (phi [rad], p [rad/s])
    h_0 = x,   h_l = act(A_l(h_{l-1}))  for l = 1 .. L + 1   (widths n_1 .. n_L, k)
    Phi(x) = [h_{L+1}, 1]                                     (k features and the constant)
    f(x)   = w^T h_{L+1} + b = [w, b]^T Phi(x)                [rad/s^2]

``A_l`` is a mean-field Gaussian layer (:mod:`fmu_controller.bayes_layers`)
for ``sdmrac`` (stochastic features) and a plain affine layer
``h W_l + b_l`` for ``dmrac``.  The head ``[w, b]`` (``k + 1`` weights) is
deterministic in both modes and used only in training: online, the MRAC
weights ``W`` take its place.

All parameters live in one flat numpy vector
``theta = [means | rho (sdmrac only) | head]`` (each block layer by layer,
weights stored ``(in, out)`` then biases), so the optimizer updates the
whole network in a few vector operations; the layers are views into it.
:meth:`FeatureNetwork.loss_and_gradient` is the training objective and its
hand-written gradient (checked against torch autograd in the tests).

The network computes in its ``dtype``, in training rounds and in the control
step alike: float32 by default (``training_precision``), float64 on request.
float32 is what the authors' PyTorch code trains in; its rounding (1e-7
relative) is far below the minibatch and Monte-Carlo noise of the gradient
(1e-2) and below the spread of the feature draws (the ``N`` draws of a step
differ by 1e-3 and more).  It halves the matrix products and makes the
activation several times cheaper (numpy's float32 ``tanh`` is vectorised,
its float64 one is not on AVX2 machines): a control step's forward pass
takes less than half the float64 time (figures in ``docs/performance.md``).
The control step evaluates the features with :class:`NumpyFeatures`, a
frozen copy of the layers (with ``sigma^2`` precomputed) taken after every
training round, in the same operations as
:func:`~fmu_controller.bayes_layers.local_reparameterisation`; the MRAC law
itself (``W``, ``u_ad``, the reference model) runs in float64.

Trained networks are written to and read from files by
:mod:`fmu_controller.weights_file`, the only module that needs torch.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from .bayes_layers import (INIT_SIGMA_RATIO, LayerWork, gaussian_kl, inverse_softplus,
                           local_reparameterisation, local_reparameterisation_backward,
                           softplus, softplus_and_slope)
from .config import ControllerConfig
from .kernel import FeatureKernel
from .modes import mode_info

#: Number of network inputs: ``(phi, p)``.
INPUTS = 2

_ACTIVATIONS: dict[str, Callable[..., np.ndarray]] = {
    "tanh": np.tanh, "relu": lambda a, out=None: np.maximum(a, 0.0, out=out)}


@dataclass(frozen=True)
class Architecture:
    """What must agree between a network file and the configuration."""

    mode: str  # one of the deep modes
    hidden: tuple[int, ...]
    features: int
    activation: str

    @classmethod
    def from_config(cls, config: ControllerConfig) -> "Architecture":
        if not config.deep:
            raise ValueError(f"mode {config.mode!r} has no feature network")
        return cls(config.mode, config.hidden_layers(), config.features, config.activation)

    @property
    def bayesian(self) -> bool:
        return mode_info(self.mode).bayesian

    @property
    def widths(self) -> tuple[int, ...]:
        """Layer widths from the input to the feature layer, ``(2, n_1, ..., n_L, k)``."""
        return (INPUTS, *self.hidden, self.features)

    def as_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "hidden": list(self.hidden), "features": self.features,
                "activation": self.activation}

    def describe(self) -> str:
        return (f"mode {self.mode}, layers {'-'.join(map(str, self.widths))}, "
                f"activation {self.activation}")


@dataclass(frozen=True)
class Objective:
    """Weights of the training loss ``nll_scale mean_b (y_b - f(x_b))^2 + kl_scale KL(q || p)
    + l2_weight ||theta||^2`` (see :mod:`fmu_controller.training_round` for the values per mode)."""

    nll_scale: float
    kl_scale: float = 0.0
    l2_weight: float = 0.0


class _Layer:
    """Views of one feature layer into the flat parameter and gradient vectors."""

    __slots__ = ("n_in", "n_out", "weight", "bias", "weight_slice", "bias_slice")

    def __init__(self, n_in: int, n_out: int, offset: int) -> None:
        self.n_in, self.n_out = n_in, n_out
        self.weight_slice = slice(offset, offset + n_in * n_out)
        self.bias_slice = slice(offset + n_in * n_out, offset + n_in * n_out + n_out)

    def weight_of(self, block: np.ndarray) -> np.ndarray:
        """This layer's ``(in, out)`` weights within a block laid out like the means."""
        return block[self.weight_slice].reshape(self.n_in, self.n_out)

    def bias_of(self, block: np.ndarray) -> np.ndarray:
        return block[self.bias_slice]


class FeatureNetwork:
    """Feature layers plus the training head (see the module docstring).

    ``rng`` initialises a new network: means (and ``dmrac`` weights) uniform
    in ``+-1/sqrt(fan_in)`` like ``torch.nn.Linear``, posterior standard
    deviations ``INIT_SIGMA_RATIO / sqrt(fan_in)``, the head uniform in
    ``+-1/sqrt(k)`` (drawn in float64, then rounded to ``dtype``).  ``theta``
    instead adopts a given parameter vector; with neither, all parameters are
    zero (a network about to be loaded).  Parameters, gradient and training
    arithmetic are in ``dtype`` (float32 or float64).
    """

    def __init__(self, arch: Architecture, prior_sigma: float,
                 rng: np.random.Generator | None = None, theta: np.ndarray | None = None,
                 dtype: Any = np.float64) -> None:
        if prior_sigma <= 0.0:
            raise ValueError(f"prior_sigma must be > 0, got {prior_sigma}")
        self.arch = arch
        self.prior_sigma = float(prior_sigma)
        self._activation = _ACTIVATIONS[arch.activation]
        widths = arch.widths
        self._layers: list[_Layer] = []
        offset = 0
        for n_in, n_out in zip(widths[:-1], widths[1:]):
            self._layers.append(_Layer(n_in, n_out, offset))
            offset += n_in * n_out + n_out
        self._n_means = offset
        k = arch.features
        self.size = offset * (2 if arch.bayesian else 1) + k + 1
        if theta is None:
            theta = np.zeros(self.size) if rng is None else self._initial_theta(rng)
        elif theta.shape != (self.size,):
            raise ValueError(f"theta has shape {theta.shape}, {arch.describe()} needs ({self.size},)")
        self.dtype = np.dtype(dtype)
        self.theta = np.array(theta, dtype=self.dtype)
        self.grad = np.zeros(self.size, dtype=self.dtype)
        self._training_work: _TrainingWork | None = None
        self._bind_views()

    def _bind_views(self) -> None:
        n = self._n_means
        self.means = self.theta[:n]
        self.rho = self.theta[n:2 * n] if self.arch.bayesian else self.theta[:0]
        self.head = self.theta[self.size - self.arch.features - 1:]
        self._grad_means = self.grad[:n]
        self._grad_rho = self.grad[n:2 * n] if self.arch.bayesian else self.grad[:0]
        self._grad_head = self.grad[self.size - self.arch.features - 1:]

    def _initial_theta(self, rng: np.random.Generator) -> np.ndarray:
        theta = np.empty(self.size)
        means = theta[:self._n_means]
        for layer in self._layers:
            bound = 1.0 / math.sqrt(layer.n_in)
            means[layer.weight_slice] = rng.uniform(-bound, bound, layer.n_in * layer.n_out)
            means[layer.bias_slice] = rng.uniform(-bound, bound, layer.n_out)
            if self.arch.bayesian:
                rho = theta[self._n_means:2 * self._n_means]
                rho[layer.weight_slice] = rho[layer.bias_slice] = inverse_softplus(
                    INIT_SIGMA_RATIO * bound)
        k = self.arch.features
        theta[self.size - k - 1:] = rng.uniform(-1.0 / math.sqrt(k), 1.0 / math.sqrt(k), k + 1)
        return theta

    def copy(self) -> "FeatureNetwork":
        """An independent copy (parameters copied, gradient zeroed)."""
        return FeatureNetwork(self.arch, self.prior_sigma, theta=self.theta, dtype=self.dtype)

    def noise_widths(self) -> tuple[int, ...]:
        """Widths of the per-layer noise ``eps`` (empty for deterministic layers)."""
        return self.arch.widths[1:] if self.arch.bayesian else ()

    # ------------------------------------------------------------------ inference
    def inference(self) -> "NumpyFeatures":
        """A frozen copy of the feature layers for the control step, in the network's precision
        (``sigma^2`` computed in float64 and rounded once)."""
        layers = []
        variance = None
        if self.arch.bayesian:
            variance = (softplus(self.rho.astype(np.float64)) ** 2).astype(self.dtype)
        for layer in self._layers:
            w, b = layer.weight_of(self.means).copy(), layer.bias_of(self.means).copy()
            if variance is None:
                layers.append((w, b, None, None))
            else:
                layers.append((w, b, layer.weight_of(variance).copy(),
                               layer.bias_of(variance).copy()))
        return NumpyFeatures(layers, self.arch.activation)

    def mean_features(self, x: np.ndarray) -> np.ndarray:
        """Features with every weight at its posterior mean (deterministic), ``(B, k)``."""
        h = x
        for layer in self._layers:
            h = self._activation(h @ layer.weight_of(self.means) + layer.bias_of(self.means))
        return h

    # ------------------------------------------------------------------ training
    def loss_and_gradient(self, x: np.ndarray, y: np.ndarray, noises: list[np.ndarray],
                          objective: Objective) -> float:
        """The loss of :class:`Objective` on the batch ``(x, y)``; its gradient goes to ``grad``.

        ``x`` is ``(B, 2)``, ``y`` ``(B,)`` [rad/s^2]; ``noises[l]`` is the
        ``(B, n_l)`` noise of layer ``l`` (ignored by deterministic layers),
        one feature draw per row.  The KL term (``sdmrac``) covers the feature
        layers, not the deterministic head; the L2 term covers all of ``theta``.
        The work arrays are kept for the batch size (a round calls this
        ``train_steps`` times with the same shapes).
        """
        bayesian = self.arch.bayesian
        work = self._work_for(x.shape[0])
        if bayesian:
            sigma, slope = softplus_and_slope(self.rho)
            variance = np.multiply(sigma, sigma, out=work.variance)
        h = x
        for i, layer in enumerate(self._layers):
            lw = work.layers[i]
            if bayesian:
                a, _ = local_reparameterisation(
                    h, layer.weight_of(self.means), layer.weight_of(variance),
                    layer.bias_of(self.means), layer.bias_of(variance), noises[i], lw)
            else:
                lw.x = h
                a = np.matmul(h, layer.weight_of(self.means), out=lw.out)
                a += layer.bias_of(self.means)
            h = self._activation(a, out=a)
        k = self.arch.features
        w = self.head[:k]
        residual = np.matmul(h, w, out=work.residual)
        residual += np.subtract(self.head[k], y, out=work.g_f)
        batch = y.shape[0]
        loss = objective.nll_scale * float(residual @ residual) / batch
        g_f = np.multiply(residual, 2.0 * objective.nll_scale / batch, out=work.g_f)
        np.matmul(g_f, h, out=self._grad_head[:k])
        self._grad_head[k] = g_f.sum()
        g_h = np.multiply.outer(g_f, w, out=work.g_h)
        for i in range(len(self._layers) - 1, -1, -1):
            layer, lw = self._layers[i], work.layers[i]
            g_a = self._activation_slope(lw.out, out=lw.mean)  # act(a) is in lw.out
            g_a *= g_h
            if bayesian:
                g_h = local_reparameterisation_backward(
                    g_a, lw, layer.weight_of(self.means), layer.weight_of(variance),
                    layer.weight_of(self._grad_means), layer.bias_of(self._grad_means),
                    layer.weight_of(self._grad_rho), layer.bias_of(self._grad_rho), i > 0)
            else:
                np.matmul(lw.x.T, g_a, out=layer.weight_of(self._grad_means))
                np.add.reduce(g_a, axis=0, out=layer.bias_of(self._grad_means))
                if i > 0:
                    g_h = np.matmul(g_a, layer.weight_of(self.means).T, out=lw.g_x)
        if bayesian:
            # _grad_rho holds dL/dsigma^2; add the KL term and chain through sigma(rho).
            kl_scale = objective.kl_scale
            loss += kl_scale * gaussian_kl(self.means, sigma, self.prior_sigma)
            c = kl_scale / self.prior_sigma ** 2
            self._grad_means += np.multiply(c, self.means, out=work.means_tmp)
            g = self._grad_rho
            g *= sigma
            g *= 2.0
            g += np.multiply(c, sigma, out=work.means_tmp)
            g -= np.divide(kl_scale, sigma, out=work.means_tmp)
            g *= slope
        if objective.l2_weight:
            loss += objective.l2_weight * float(self.theta @ self.theta)
            self.grad += np.multiply(2.0 * objective.l2_weight, self.theta, out=work.theta_tmp)
        return loss

    def _work_for(self, batch: int) -> "_TrainingWork":
        work = self._training_work
        if work is None or work.batch != batch:
            work = self._training_work = _TrainingWork(self, batch)
        return work

    def _activation_slope(self, h: np.ndarray, out: np.ndarray) -> np.ndarray:
        """``act'(a)`` from the activation's output ``h = act(a)``, into ``out``."""
        if self.arch.activation == "tanh":
            np.multiply(h, h, out=out)
            return np.subtract(1.0, out, out=out)
        return np.greater(h, 0.0, out=out)

    # ------------------------------------------------------------------ parameters
    def head_weights(self) -> np.ndarray:
        """The head as float64 output-layer weights ``W = [w, b]`` (``k + 1`` entries)."""
        return self.head.astype(np.float64)

    def set_head(self, W: np.ndarray) -> None:
        """Set the head to ``W = [w, b]``."""
        if W.shape != self.head.shape:
            raise ValueError(f"W has shape {W.shape}, the head needs {self.head.shape}")
        self.head[...] = W

    def all_finite(self) -> bool:
        return bool(np.isfinite(self.theta).all())

    def state_arrays(self) -> dict[str, np.ndarray]:
        """All parameters as float64 copies (exact for float32 too), named and shaped like a
        torch ``state_dict``: ``layers.<l>.weight_mu`` ``(out, in)``, ..., ``head.weight``
        ``(1, k)``, ``head.bias``."""
        arrays: dict[str, np.ndarray] = {}
        for i, layer in enumerate(self._layers):
            if self.arch.bayesian:
                arrays[f"layers.{i}.weight_mu"] = layer.weight_of(self.means).T.astype(np.float64)
                arrays[f"layers.{i}.bias_mu"] = layer.bias_of(self.means).astype(np.float64)
                arrays[f"layers.{i}.weight_rho"] = layer.weight_of(self.rho).T.astype(np.float64)
                arrays[f"layers.{i}.bias_rho"] = layer.bias_of(self.rho).astype(np.float64)
            else:
                arrays[f"layers.{i}.weight"] = layer.weight_of(self.means).T.astype(np.float64)
                arrays[f"layers.{i}.bias"] = layer.bias_of(self.means).astype(np.float64)
        k = self.arch.features
        arrays["head.weight"] = self.head[:k].reshape(1, k).astype(np.float64)
        arrays["head.bias"] = self.head[k:].astype(np.float64)
        return arrays

    def load_state_arrays(self, arrays: dict[str, Any]) -> None:
        """Inverse of :meth:`state_arrays`; ``ValueError`` if names or shapes differ."""
        expected = {name: value.shape for name, value in self.state_arrays().items()}
        given = {name: np.shape(value) for name, value in arrays.items()}
        if given != expected:
            missing = sorted(set(expected) - set(given))
            extra = sorted(set(given) - set(expected))
            wrong = sorted(n for n in set(expected) & set(given) if expected[n] != given[n])
            raise ValueError(f"network parameters do not fit {self.arch.describe()}: missing "
                             f"{missing}, unexpected {extra}, wrong shape {wrong}")
        for i, layer in enumerate(self._layers):
            names = (("weight_mu", "bias_mu", "weight_rho", "bias_rho") if self.arch.bayesian
                     else ("weight", "bias"))
            blocks = (self.means, self.means, self.rho, self.rho)
            for name, block in zip(names, blocks):
                value = np.asarray(arrays[f"layers.{i}.{name}"], dtype=self.dtype)
                if name.startswith("weight"):
                    layer.weight_of(block)[...] = value.T
                else:
                    layer.bias_of(block)[...] = value
        k = self.arch.features
        self.head[:k] = np.asarray(arrays["head.weight"], dtype=self.dtype).reshape(k)
        self.head[k:] = np.asarray(arrays["head.bias"], dtype=self.dtype)


class _TrainingWork:
    """Work arrays of :meth:`FeatureNetwork.loss_and_gradient` for one batch size: a
    :class:`~fmu_controller.bayes_layers.LayerWork` per layer (deterministic layers use its
    ``x``, ``out``, ``mean`` and ``g_x``), and the head's and the KL term's."""

    def __init__(self, net: FeatureNetwork, batch: int) -> None:
        dt = net.dtype
        self.batch = batch
        self.layers = [LayerWork(batch, batch, layer.n_in, layer.n_out, dt, backward=True)
                       for layer in net._layers]
        self.residual, self.g_f = np.empty(batch, dt), np.empty(batch, dt)
        self.g_h = np.empty((batch, net.arch.features), dt)
        self.variance = np.empty(net.means.size, dt) if net.arch.bayesian else None
        self.means_tmp = np.empty(net.means.size, dt)
        self.theta_tmp = np.empty(net.size, dt)


class NumpyFeatures:
    """Feature layers as numpy arrays of one precision: ``(mu^T, mu_b, (sigma^2)^T, sigma_b^2)``
    per layer (deterministic layers have no variance entries and compute ``x W + b``).

    Evaluated in the network's own precision (see the module docstring), with
    the work arrays of the last input shape kept between calls: the control
    step evaluates ``N`` draws at one state every step and allocates nothing.
    :meth:`basis_draws` runs the compiled kernel (:class:`~fmu_controller.kernel.FeatureKernel`,
    float32 networks) where it is available, else these numpy operations, its reference.
    """

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray, np.ndarray | None,
                                          np.ndarray | None]], activation: str) -> None:
        self.layers = layers
        self.dtype = layers[0][0].dtype
        self.activation = _ACTIVATIONS[activation]
        self._shape: tuple[int, int] | None = None  # (input rows, noise rows) of the work arrays
        self._input = np.empty((0, 0), self.dtype)
        self._work: list[LayerWork] = []
        self.kernel = FeatureKernel.create(layers, activation)

    def __call__(self, x: np.ndarray, noises: list[np.ndarray],
                 out: np.ndarray | None = None) -> np.ndarray:
        """``h_{L+1}`` for inputs ``x`` ``(B, 2)`` and noise rows ``noises[l]`` ``(N, n_l)``
        (``N = B``, or ``B = 1`` broadcast against ``N`` rows): ``(max(B, N), k)`` in the
        network's precision, or written into ``out`` (a float array of that shape).  Bayesian
        layers are :func:`~fmu_controller.bayes_layers.local_reparameterisation`."""
        shape = (x.shape[0], noises[0].shape[0] if noises else x.shape[0])
        if self._shape != shape:
            self._allocate(*shape)
        h = self._input
        h[...] = x
        for i, (w_t, b, var_t, var_b) in enumerate(self.layers):
            work = self._work[i]
            if var_t is None:
                a = np.matmul(h, w_t, out=work.out)
                a += b
            else:
                a, _ = local_reparameterisation(h, w_t, var_t, b, var_b, noises[i], work)
            h = self.activation(a, out=a)
        if out is None:
            return h.copy()
        out[...] = h
        return out

    def basis_draws(self, x: np.ndarray, noises: list[np.ndarray]) -> np.ndarray:
        """The basis ``[h_{L+1}, 1]`` of the MRAC law at one input ``x`` ``(1, 2)`` for the
        noise rows ``noises[l]`` ``(N, n_l)``: ``(N, k + 1)`` in float64 (one row for
        deterministic layers).  The control step and the refit at a swap both evaluate the
        current state through here, so they see the same numbers: float32 matrix products of
        a different number of rows round differently."""
        if self.kernel is not None:
            return self.kernel.basis_draws(float(x[0, 0]), float(x[0, 1]), noises)
        return self.reference_basis_draws(x, noises)

    def reference_basis_draws(self, x: np.ndarray, noises: list[np.ndarray]) -> np.ndarray:
        """:meth:`basis_draws` in numpy, the kernel's reference."""
        out = np.empty((noises[0].shape[0] if noises else 1, self.layers[-1][0].shape[1] + 1))
        self(x, noises, out=out[:, :-1])
        out[:, -1] = 1.0
        return out

    def _allocate(self, rows: int, draws: int) -> None:
        self._input = np.empty((rows, self.layers[0][0].shape[0]), self.dtype)
        self._work = []
        n = max(rows, draws)
        for w_t, _, var_t, _ in self.layers:
            n_in, n_out = w_t.shape
            # a Bayesian layer's input has `rows` rows, its output `n` (broadcast over the noise)
            self._work.append(LayerWork(rows, n if var_t is not None else rows, n_in, n_out,
                                        self.dtype))
            rows = n if var_t is not None else rows
        self._shape = (self._input.shape[0], draws)
