"""Mean-field Gaussian layers trained by Bayes by Backprop (Blundell et al. 2015), in numpy.

Written for this project: the noise must be supplied explicitly (the ``N``
feature draws of a control step are fixed between two resamplings, see
:mod:`fmu_controller.learner`), and at the network's size (a few 10^4
weights, minibatches of 100) a hand-written backward pass in numpy beats
torch's autograd, whose per-operation overhead dominates (figures in
docs/design.md).  The gradients are checked against torch autograd in the tests.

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
matrix products.  An input of one row is broadcast against ``N`` noise rows,
which gives ``N`` draws at one point in one pass.

Backward pass (:func:`local_reparameterisation_backward`), for the gradient
``g_a = dL/da`` with ``s = sqrt(var)``::

    dL/dmu = x^T g_a                 dL/dmu_b = sum_rows g_a
    g_v    = g_a eps / (2 s)         (dL/dvar)
    dL/dsigma^2 = (x^2)^T g_v        dL/dsigma_b^2 = sum_rows g_v
    dL/dx  = g_a mu^T + 2 x (g_v (sigma^2)^T)

KL divergence of the posterior from the prior, in closed form and summed over
all weights and biases (:func:`gaussian_kl`), and its gradient::

    KL = sum [ log(prior_sigma / sigma) + (sigma^2 + mu^2) / (2 prior_sigma^2) - 1/2 ]
    dKL/dmu = mu / prior_sigma^2,   dKL/dsigma = sigma / prior_sigma^2 - 1 / sigma

and ``dsigma/drho = sigmoid(rho) = 1 - exp(-sigma)`` (:func:`softplus_and_slope`).

Units: the layers are dimensionless maps; the network's inputs are
``(phi [rad], p [rad/s])`` and its output is in rad/s^2 (see
:mod:`fmu_controller.network`).
"""
from __future__ import annotations

import math

import numpy as np

#: Initial posterior standard deviation relative to the initial weight scale
#: ``1 / sqrt(fan_in)``: ``sigma_0 = INIT_SIGMA_RATIO / sqrt(fan_in)``, so the
#: initial pre-activation noise is a fixed fraction of its signal in every layer.
INIT_SIGMA_RATIO = 0.1

#: Above this ``rho``, ``log1p(exp(rho))`` is replaced by the overflow-free form.
_SOFTPLUS_FAST_LIMIT = 30.0


def softplus(rho: np.ndarray) -> np.ndarray:
    """``sigma = log(1 + exp(rho))``, accurate and overflow-free for every ``rho``."""
    if rho.size and float(rho.max()) > _SOFTPLUS_FAST_LIMIT:
        return np.logaddexp(0.0, rho)
    return np.log1p(np.exp(rho))


def softplus_and_slope(rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(sigma, dsigma/drho) = (softplus(rho), sigmoid(rho))``, the slope as ``-expm1(-sigma)``
    (exact: ``exp(-softplus(rho)) = 1 / (1 + exp(rho)) = 1 - sigmoid(rho)``)."""
    sigma = softplus(rho)
    slope = np.expm1(-sigma)
    np.negative(slope, out=slope)
    return sigma, slope


def inverse_softplus(sigma: float) -> float:
    """``rho`` with ``softplus(rho) = sigma`` (``sigma > 0``)."""
    return math.log(math.expm1(sigma))


def local_reparameterisation(x: np.ndarray, weight_mu_t: np.ndarray, weight_var_t: np.ndarray,
                             bias_mu: np.ndarray, bias_var: np.ndarray,
                             noise: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sampled pre-activations ``a = x mu^T + mu_b + s * eps`` and their standard deviation
    ``s = sqrt(x^2 (sigma^2)^T + sigma_b^2)``.

    ``x`` is ``(B, in)``, ``weight_*_t`` are ``(in, out)`` (transposed),
    ``bias_*`` are ``(out,)`` and ``noise`` is ``(B, out)`` or ``(N, out)``
    with ``B = 1`` (broadcast: ``N`` draws at one input).  Training keeps
    ``s`` for :func:`local_reparameterisation_backward`.
    """
    sd = np.sqrt((x * x) @ weight_var_t + bias_var)
    return x @ weight_mu_t + bias_mu + sd * noise, sd


class LayerCache:
    """What the backward pass of one Bayesian layer needs from its forward pass."""

    __slots__ = ("x", "sd", "noise")

    def __init__(self, x: np.ndarray, sd: np.ndarray, noise: np.ndarray) -> None:
        self.x, self.sd, self.noise = x, sd, noise


def local_reparameterisation_backward(g_a: np.ndarray, cache: LayerCache, weight_mu_t: np.ndarray,
                                      weight_var_t: np.ndarray, g_weight_mu_t: np.ndarray,
                                      g_bias_mu: np.ndarray, g_weight_var_t: np.ndarray,
                                      g_bias_var: np.ndarray,
                                      need_input_grad: bool) -> np.ndarray | None:
    """Gradients of one layer (module docstring) from ``g_a = dL/da``, ``(B, out)``.

    Writes ``dL/dmu^T, dL/dmu_b, dL/d(sigma^2)^T, dL/dsigma_b^2`` into the
    given arrays and returns ``dL/dx`` (``None`` unless ``need_input_grad``).
    """
    g_v = g_a * cache.noise
    g_v /= cache.sd
    g_v *= 0.5
    np.matmul(cache.x.T, g_a, out=g_weight_mu_t)
    np.sum(g_a, axis=0, out=g_bias_mu)
    np.matmul((cache.x * cache.x).T, g_v, out=g_weight_var_t)
    np.sum(g_v, axis=0, out=g_bias_var)
    if not need_input_grad:
        return None
    g_x = g_v @ weight_var_t.T
    g_x *= cache.x
    g_x *= 2.0
    g_x += g_a @ weight_mu_t.T
    return g_x


def gaussian_kl(mu: np.ndarray, sigma: np.ndarray, prior_sigma: float) -> float:
    """``sum KL(N(mu, sigma^2) || N(0, prior_sigma^2))`` over all elements [nats].

    Evaluated as ``n (log prior_sigma - 1/2) - sum log sigma
    + (sum sigma^2 + sum mu^2) / (2 prior_sigma^2)``: reductions instead of
    elementwise temporaries (this runs at every training step).
    """
    return (mu.size * (math.log(prior_sigma) - 0.5) - float(np.log(sigma).sum())
            + (float(sigma @ sigma) + float(mu @ mu)) * (0.5 / prior_sigma ** 2))
