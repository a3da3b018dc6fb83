"""Mean-field Gaussian linear layer trained by Bayes by Backprop (Blundell et al. 2015).

Written for this project: we chose not to depend on an unmaintained BNN
library, and writing the layer here lets the noise be supplied explicitly,
which the controller needs (the ``N`` feature draws of a control step are
fixed between two resamplings, see :mod:`fmu_controller.learner`).

Variational posterior, independent for every weight ``w_ij`` and bias ``b_j``::

    q(w_ij) = N(mu_ij, sigma_ij^2),   sigma_ij = softplus(rho_ij) = log(1 + exp(rho_ij))

with the prior ``p(w) = N(0, prior_sigma^2)`` for every weight and bias.

Forward pass with the local reparameterisation trick (Kingma et al. 2015):
instead of sampling the weights, sample the pre-activations, which for an
input row ``x`` are Gaussian with

    mean_j = sum_i x_i mu_ij + mu_b_j
    var_j  = sum_i x_i^2 sigma_ij^2 + sigma_b_j^2
    a_j    = mean_j + sqrt(var_j) eps_j,   eps_j ~ N(0, 1)

(:func:`local_reparameterisation`).  This has the same distribution per
input row as sampling the weights, a lower-variance gradient, and costs two
matrix products.  The noise ``eps`` is either supplied (one row per draw; an
input of one row is broadcast against ``N`` noise rows, which gives ``N``
draws at one point in one pass) or drawn from a given ``torch.Generator``.

KL divergence of the posterior from the prior, in closed form and summed over
all weights and biases::

    KL(q || p) = sum [ log(prior_sigma / sigma) + (sigma^2 + mu^2) / (2 prior_sigma^2) - 1/2 ]
"""
from __future__ import annotations

import math
from typing import Any, Callable

import torch
from torch import nn
from torch.nn import functional as F

#: Initial posterior standard deviation relative to the initial weight scale
#: ``1 / sqrt(fan_in)``: ``sigma_0 = INIT_SIGMA_RATIO / sqrt(fan_in)``, so the
#: initial pre-activation noise is a fixed fraction of its signal in every layer.
INIT_SIGMA_RATIO = 0.1


def local_reparameterisation(x: Any, weight_mu_t: Any, weight_var_t: Any, bias_mu: Any,
                             bias_var: Any, noise: Any, sqrt: Callable[[Any], Any]) -> Any:
    """Sampled pre-activations ``x mu^T + mu_b + sqrt(x^2 (sigma^2)^T + sigma_b^2) * eps``.

    The single definition of the math, shared by the torch layer and the numpy
    inference path of :mod:`fmu_controller.network`: the arguments are torch
    tensors or numpy arrays alike (``sqrt`` is ``torch.sqrt`` or ``np.sqrt``).
    ``x`` is ``(B, in)``, ``weight_*_t`` are ``(in, out)`` (transposed),
    ``bias_*`` are ``(out,)`` and ``noise`` is ``(B, out)`` or ``(N, out)``
    with ``B = 1`` (broadcast: ``N`` draws at one input).
    """
    mean = x @ weight_mu_t + bias_mu
    var = (x * x) @ weight_var_t + bias_var
    return mean + sqrt(var) * noise


def gaussian_kl(mu: torch.Tensor, sigma: torch.Tensor, prior_sigma: float) -> torch.Tensor:
    """``sum KL(N(mu, sigma^2) || N(0, prior_sigma^2))`` over all elements (nats).

    Evaluated as ``n (log prior_sigma - 1/2) - sum log sigma
    + (sum sigma^2 + sum mu^2) / (2 prior_sigma^2)``: three reductions instead
    of elementwise temporaries (this runs at every training step).
    """
    n = mu.numel()
    return (n * (math.log(prior_sigma) - 0.5) - torch.log(sigma).sum()
            + (sigma.square().sum() + mu.square().sum()) * (0.5 / prior_sigma ** 2))


class BayesLinear(nn.Module):
    """Affine layer with mean-field Gaussian weights and biases (see the module docstring).

    Parameters are ``weight_mu``, ``weight_rho`` of shape ``(out, in)`` and
    ``bias_mu``, ``bias_rho`` of shape ``(out,)``; ``sigma = softplus(rho)``.
    Means are initialised like ``nn.Linear`` (uniform in ``+-1/sqrt(in)``),
    standard deviations to ``INIT_SIGMA_RATIO / sqrt(in)``.
    """

    def __init__(self, in_features: int, out_features: int, prior_sigma: float,
                 generator: torch.Generator | None = None, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        if prior_sigma <= 0.0:
            raise ValueError(f"prior_sigma must be > 0, got {prior_sigma}")
        self.in_features = in_features
        self.out_features = out_features
        self.prior_sigma = float(prior_sigma)
        bound = 1.0 / math.sqrt(in_features)
        sigma0 = INIT_SIGMA_RATIO * bound
        rho0 = math.log(math.expm1(sigma0))  # softplus^-1(sigma0)
        self.weight_mu = nn.Parameter(torch.empty(out_features, in_features, dtype=dtype))
        self.bias_mu = nn.Parameter(torch.empty(out_features, dtype=dtype))
        with torch.no_grad():
            self.weight_mu.uniform_(-bound, bound, generator=generator)
            self.bias_mu.uniform_(-bound, bound, generator=generator)
        self.weight_rho = nn.Parameter(torch.full((out_features, in_features), rho0, dtype=dtype))
        self.bias_rho = nn.Parameter(torch.full((out_features,), rho0, dtype=dtype))

    @property
    def weight_sigma(self) -> torch.Tensor:
        return F.softplus(self.weight_rho)

    @property
    def bias_sigma(self) -> torch.Tensor:
        return F.softplus(self.bias_rho)

    def forward(self, x: torch.Tensor, noise: torch.Tensor | None = None,
                generator: torch.Generator | None = None) -> torch.Tensor:
        """Sampled pre-activations for input ``x`` of shape ``(B, in)``.

        ``noise`` (``(B, out)``, or ``(N, out)`` with ``B = 1``) fixes the draw;
        without it, ``eps ~ N(0, I)`` of shape ``(B, out)`` comes from ``generator``.
        """
        return self._sample(x, self.weight_sigma, self.bias_sigma, noise, generator)

    def forward_with_kl(self, x: torch.Tensor,
                        generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(forward(x, generator=generator), kl())`` sharing one evaluation of ``softplus``."""
        ws, bs = self.weight_sigma, self.bias_sigma
        return self._sample(x, ws, bs, None, generator), self._kl(ws, bs)

    def forward_mean(self, x: torch.Tensor) -> torch.Tensor:
        """Pre-activations with the weights at their posterior means, ``x mu^T + mu_b``."""
        return F.linear(x, self.weight_mu, self.bias_mu)

    def kl(self) -> torch.Tensor:
        """Closed-form ``KL(q || p)`` summed over all weights and biases (nats)."""
        return self._kl(self.weight_sigma, self.bias_sigma)

    def _sample(self, x: torch.Tensor, ws: torch.Tensor, bs: torch.Tensor,
                noise: torch.Tensor | None, generator: torch.Generator | None) -> torch.Tensor:
        if noise is None:
            noise = torch.randn(x.shape[0], self.out_features, generator=generator,
                                dtype=x.dtype, device=x.device)
        return local_reparameterisation(x, self.weight_mu.t(), ws.square().t(), self.bias_mu,
                                        bs.square(), noise, torch.sqrt)

    def _kl(self, ws: torch.Tensor, bs: torch.Tensor) -> torch.Tensor:
        return (gaussian_kl(self.weight_mu, ws, self.prior_sigma)
                + gaussian_kl(self.bias_mu, bs, self.prior_sigma))

    def extra_repr(self) -> str:
        return (f"in_features={self.in_features}, out_features={self.out_features}, "
                f"prior_sigma={self.prior_sigma:g}")
