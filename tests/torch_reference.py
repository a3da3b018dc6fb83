"""An independent torch implementation of the feature network, for checking ours.

It rebuilds the network from :meth:`FeatureNetwork.state_arrays` (torch's
own layout: weights ``(out, in)``) and evaluates the forward pass with
``torch.nn.functional``, the KL term with ``torch.distributions`` and the
gradient with autograd, so nothing but the equations is shared with
:mod:`fmu_controller.network`.
"""
from __future__ import annotations

import numpy as np
import torch
from torch.distributions import Normal, kl_divergence
from torch.nn import functional as F

from fmu_controller.network import FeatureNetwork, Objective


def parameters(net: FeatureNetwork) -> dict[str, torch.Tensor]:
    """The network's parameters as float64 leaf tensors that record gradients."""
    return {name: torch.tensor(value, dtype=torch.float64, requires_grad=True)
            for name, value in net.state_arrays().items()}


def features(net: FeatureNetwork, params: dict[str, torch.Tensor], x: np.ndarray,
             noises: list[np.ndarray]) -> torch.Tensor:
    """``h_{L+1}(x)``; Bayesian layers use ``a = x mu^T + b + sqrt(x^2 sigma^2T + s_b^2) eps``."""
    act = torch.tanh if net.arch.activation == "tanh" else torch.relu
    h = torch.as_tensor(x, dtype=torch.float64)
    for i in range(len(net.arch.widths) - 1):
        if net.arch.bayesian:
            sw = F.softplus(params[f"layers.{i}.weight_rho"])
            sb = F.softplus(params[f"layers.{i}.bias_rho"])
            mean = F.linear(h, params[f"layers.{i}.weight_mu"], params[f"layers.{i}.bias_mu"])
            var = F.linear(h.square(), sw.square(), sb.square())
            h = act(mean + var.sqrt() * torch.as_tensor(noises[i], dtype=torch.float64))
        else:
            h = act(F.linear(h, params[f"layers.{i}.weight"], params[f"layers.{i}.bias"]))
    return h


def loss(net: FeatureNetwork, params: dict[str, torch.Tensor], x: np.ndarray, y: np.ndarray,
         noises: list[np.ndarray], objective: Objective) -> torch.Tensor:
    """The training loss of :class:`~fmu_controller.network.Objective` on ``(x, y)``."""
    h = features(net, params, x, noises)
    f = F.linear(h, params["head.weight"], params["head.bias"]).squeeze(-1)
    value = objective.nll_scale * (torch.as_tensor(y, dtype=torch.float64) - f).square().mean()
    if net.arch.bayesian:
        prior = Normal(torch.zeros((), dtype=torch.float64),
                       torch.tensor(net.prior_sigma, dtype=torch.float64))
        kl = sum(kl_divergence(Normal(params[f"layers.{i}.{kind}_mu"],
                                      F.softplus(params[f"layers.{i}.{kind}_rho"])), prior).sum()
                 for i in range(len(net.arch.widths) - 1) for kind in ("weight", "bias"))
        value = value + objective.kl_scale * kl
    if objective.l2_weight:
        value = value + objective.l2_weight * sum(p.square().sum() for p in params.values())
    return value


def gradient(net: FeatureNetwork, x: np.ndarray, y: np.ndarray, noises: list[np.ndarray],
             objective: Objective) -> tuple[float, dict[str, np.ndarray]]:
    """``(loss, {name: dloss/dparameter})`` by autograd."""
    params = parameters(net)
    value = loss(net, params, x, y, noises, objective)
    value.backward()
    return float(value.detach()), {name: p.grad.numpy() for name, p in params.items()}
