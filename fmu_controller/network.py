"""The deep feature network of DMRAC / S-DMRAC, its numpy inference copy, and its file format.

Architecture (``config.hidden_layers() = (n_1, ..., n_L)``, ``k = config.features``)::

    x = (phi [rad], p [rad/s])
    h_0 = x,   h_l = act(A_l(h_{l-1}))  for l = 1 .. L + 1   (widths n_1 .. n_L, k)
    Phi(x) = [h_{L+1}, 1]                                     (k features and the constant)
    f(x)   = w^T h_{L+1} + b = [w, b]^T Phi(x)                [rad/s^2]

``A_l`` is a :class:`~fmu_controller.bayes_layers.BayesLinear` layer for
``sdmrac`` (stochastic features) and a plain ``nn.Linear`` for ``dmrac``.  The
head ``[w, b]`` (``k + 1`` weights) is deterministic in both modes and used
only in training: online, the MRAC weights ``W`` take its place.

The control step evaluates the features with :class:`NumpyFeatures`, a
float64 numpy copy of the layers refreshed after every training round (torch's
per-operation overhead would dominate at this size); it calls the same
:func:`~fmu_controller.bayes_layers.local_reparameterisation` as the torch
layers, so the math has one definition, and the tests check both agree.

A trained network is saved with ``torch.save`` as a plain dict of tensors and
metadata (format tag, version, mode, architecture) and loaded with
``torch.load(path, weights_only=True)``; a missing, unreadable or mismatched
file raises :class:`WeightsFileError`, whose message names the file and the
problem.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import torch
from torch import nn

from .bayes_layers import BayesLinear, local_reparameterisation
from .config import ConfigError, ControllerConfig

#: Number of network inputs: ``(phi, p)``.
INPUTS = 2
FILE_FORMAT = "s-dmrac-feature-network"
FILE_VERSION = 1

_TORCH_ACT: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "tanh": torch.tanh, "relu": torch.relu}
_NUMPY_ACT: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "tanh": np.tanh, "relu": lambda a: np.maximum(a, 0.0)}


class WeightsFileError(ConfigError):
    """A network file is missing, unreadable or does not match the configured architecture."""


@dataclass(frozen=True)
class Architecture:
    """What must agree between a network file and the configuration."""

    mode: str  # "dmrac" or "sdmrac"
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
        return self.mode == "sdmrac"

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


class FeatureNetwork(nn.Module):
    """Feature layers plus the training head (see the module docstring); float64 throughout."""

    def __init__(self, arch: Architecture, prior_sigma: float, generator: torch.Generator) -> None:
        super().__init__()
        self.arch = arch
        self.activation = _TORCH_ACT[arch.activation]
        widths = arch.widths
        layers: list[nn.Module] = []
        for n_in, n_out in zip(widths[:-1], widths[1:]):
            if arch.bayesian:
                layers.append(BayesLinear(n_in, n_out, prior_sigma, generator))
            else:
                layers.append(_linear(n_in, n_out, generator))
        self.layers = nn.ModuleList(layers)
        self.head = _linear(arch.features, 1, generator)

    def noise_widths(self) -> tuple[int, ...]:
        """Widths of the per-layer noise ``eps`` (empty for deterministic layers)."""
        return self.arch.widths[1:] if self.arch.bayesian else ()

    def features(self, x: torch.Tensor, noises: list[torch.Tensor] | None = None,
                 generator: torch.Generator | None = None) -> torch.Tensor:
        """``h_{L+1}(x)``, shape ``(B, k)`` (without the constant feature).

        Bayesian layers use ``noises[l]`` if given (``(B, n_l)``, or ``(N, n_l)``
        for a one-row ``x``: ``N`` draws at one point), else noise from ``generator``.
        """
        h = x
        for i, layer in enumerate(self.layers):
            if self.arch.bayesian:
                h = layer(h, None if noises is None else noises[i], generator)
            else:
                h = layer(h)
            h = self.activation(h)
        return h

    def mean_features(self, x: torch.Tensor) -> torch.Tensor:
        """Features with every weight at its posterior mean (deterministic), ``(B, k)``."""
        h = x
        for layer in self.layers:
            h = self.activation(layer.forward_mean(h) if self.arch.bayesian else layer(h))
        return h

    def forward(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Head output ``f(x) = w^T h_{L+1}(x) + b`` for one feature draw per row, shape ``(B,)``."""
        return self.head(self.features(x, generator=generator)).squeeze(-1)

    def forward_with_kl(self, x: torch.Tensor,
                        generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(forward(x), kl())`` in one pass (the training step's two terms)."""
        if not self.arch.bayesian:
            return self.forward(x), torch.zeros((), dtype=torch.float64)
        h = x
        kl = torch.zeros((), dtype=torch.float64)
        for layer in self.layers:
            a, layer_kl = layer.forward_with_kl(h, generator)
            h = self.activation(a)
            kl = kl + layer_kl
        return self.head(h).squeeze(-1), kl

    def squared_norm(self) -> torch.Tensor:
        """``||theta||^2`` over all parameters (the L2 regulariser of ``dmrac``)."""
        return sum((p.pow(2).sum() for p in self.parameters()), torch.zeros((), dtype=torch.float64))

    def head_weights(self) -> np.ndarray:
        """The head as output-layer weights ``W = [w, b]`` (``k + 1`` entries)."""
        with torch.no_grad():
            return np.concatenate([self.head.weight[0].numpy(), self.head.bias.numpy()]).astype(
                np.float64)

    def set_head(self, W: np.ndarray) -> None:
        """Set the head to ``W = [w, b]``."""
        k = self.arch.features
        if W.shape != (k + 1,):
            raise ValueError(f"W has shape {W.shape}, the head needs ({k + 1},)")
        with torch.no_grad():
            self.head.weight.copy_(torch.from_numpy(W[:k]).reshape(1, k))
            self.head.bias.copy_(torch.from_numpy(W[k:]))

    def state_arrays(self) -> dict[str, np.ndarray]:
        """All parameters as float64 numpy copies (for FMU states, which hold no tensors)."""
        return {k: v.detach().numpy().copy() for k, v in self.state_dict().items()}

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """Inverse of :meth:`state_arrays`; ``ValueError`` if names or shapes differ."""
        try:
            self.load_state_dict({k: torch.from_numpy(np.array(v, dtype=np.float64))
                                  for k, v in arrays.items()}, strict=True)
        except RuntimeError as exc:
            raise ValueError(f"network parameters do not fit {self.arch.describe()}: {exc}") from None

    def all_finite(self) -> bool:
        return all(bool(torch.isfinite(p).all()) for p in self.parameters())

    def numpy_copy(self) -> "NumpyFeatures":
        """A float64 numpy copy of the feature layers for the control step."""
        layers = []
        with torch.no_grad():
            for layer in self.layers:
                if self.arch.bayesian:
                    ws, bs = layer.weight_sigma, layer.bias_sigma
                    layers.append((_np(layer.weight_mu.t()), _np(layer.bias_mu),
                                   _np(ws.square().t()), _np(bs.square())))
                else:
                    layers.append((_np(layer.weight.t()), _np(layer.bias), None, None))
        return NumpyFeatures(layers, self.arch.activation)


class NumpyFeatures:
    """Feature layers as float64 numpy arrays: ``(mu^T, mu_b, (sigma^2)^T, sigma_b^2)`` per layer.

    Deterministic layers have no variance entries and compute ``x W^T + b``.
    """

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray, np.ndarray | None,
                                          np.ndarray | None]], activation: str) -> None:
        self.layers = layers
        self.activation = _NUMPY_ACT[activation]

    def __call__(self, x: np.ndarray, noises: list[np.ndarray]) -> np.ndarray:
        """``h_{L+1}`` for ``x`` of shape ``(1, 2)``: ``(N, k)`` with ``N`` noise rows, else ``(1, k)``."""
        h = x
        for i, (w_t, b, var_t, var_b) in enumerate(self.layers):
            if var_t is None:
                a = h @ w_t + b
            else:
                a = local_reparameterisation(h, w_t, var_t, b, var_b, noises[i], np.sqrt)
            h = self.activation(a)
        return h


# ------------------------------------------------------------------ file format
def save_network(path: str, net: FeatureNetwork) -> None:
    """Write ``net`` to ``path`` atomically (a temporary file renamed over the target)."""
    payload = {"format": FILE_FORMAT, "version": FILE_VERSION,
               "architecture": net.arch.as_dict(),
               "state": {k: v.detach().clone() for k, v in net.state_dict().items()}}
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        torch.save(payload, tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def load_network(path: str, arch: Architecture, prior_sigma: float) -> FeatureNetwork:
    """Read a network saved by :func:`save_network` that must have architecture ``arch``."""
    if not os.path.isfile(path):
        raise WeightsFileError(f"weights_file {path!r}: no such file")
    try:
        payload = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as exc:  # torch raises pickle, zip and runtime errors alike
        raise WeightsFileError(f"weights_file {path!r}: not a readable network file "
                               f"({type(exc).__name__}: {exc})") from exc
    if not isinstance(payload, dict) or payload.get("format") != FILE_FORMAT:
        raise WeightsFileError(f"weights_file {path!r}: not a {FILE_FORMAT} file")
    if payload.get("version") != FILE_VERSION:
        raise WeightsFileError(f"weights_file {path!r}: format version {payload.get('version')!r}, "
                               f"this controller reads version {FILE_VERSION}")
    saved = payload.get("architecture", {})
    try:
        found = Architecture(str(saved["mode"]), tuple(int(n) for n in saved["hidden"]),
                             int(saved["features"]), str(saved["activation"]))
    except (KeyError, TypeError, ValueError):
        raise WeightsFileError(f"weights_file {path!r}: architecture metadata missing or "
                               f"malformed: {saved!r}") from None
    if found != arch:
        raise WeightsFileError(f"weights_file {path!r} holds a network of {found.describe()}, "
                               f"the configuration needs {arch.describe()}")
    net = FeatureNetwork(arch, prior_sigma, torch.Generator().manual_seed(0))
    state = payload.get("state")
    try:
        net.load_state_dict(state, strict=True)
    except (RuntimeError, TypeError, AttributeError) as exc:
        raise WeightsFileError(f"weights_file {path!r}: parameters do not fit {arch.describe()} "
                               f"({exc})") from exc
    if not net.all_finite():
        raise WeightsFileError(f"weights_file {path!r}: the network has non-finite parameters")
    return net


# ------------------------------------------------------------------ helpers
def _linear(n_in: int, n_out: int, generator: torch.Generator) -> nn.Linear:
    """``nn.Linear`` in float64, initialised like torch's default (uniform in ``+-1/sqrt(n_in)``)
    but from ``generator``: ``skip_init`` keeps the constructor off the global RNG."""
    layer = nn.utils.skip_init(nn.Linear, n_in, n_out, dtype=torch.float64)
    bound = 1.0 / float(np.sqrt(n_in))
    with torch.no_grad():
        layer.weight.uniform_(-bound, bound, generator=generator)
        layer.bias.uniform_(-bound, bound, generator=generator)
    return layer


def _np(t: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().numpy(), dtype=np.float64)
