"""BayesLinear: closed-form KL, local reparameterisation statistics, Monte-Carlo feature means."""
from __future__ import annotations

import math

import pytest
import torch
from torch.distributions import Normal, kl_divergence

from fmu_controller.bayes_layers import BayesLinear
from fmu_controller.config import ControllerConfig
from fmu_controller.network import Architecture, FeatureNetwork


def _layer(n_in: int, n_out: int, prior_sigma: float, seed: int) -> BayesLinear:
    """A layer with random means and standard deviations spread over two decades."""
    g = torch.Generator().manual_seed(seed)
    layer = BayesLinear(n_in, n_out, prior_sigma, g)
    with torch.no_grad():
        layer.weight_mu.normal_(0.0, 0.7, generator=g)
        layer.bias_mu.normal_(0.0, 0.7, generator=g)
        layer.weight_rho.uniform_(-5.0, 0.5, generator=g)
        layer.bias_rho.uniform_(-5.0, 0.5, generator=g)
    return layer


@pytest.mark.parametrize("prior_sigma", [0.1, 1.0, 3.0])
def test_kl_equals_the_sum_of_torch_distributions_gaussian_kls(prior_sigma):
    layer = _layer(7, 5, prior_sigma, seed=1)
    with torch.no_grad():
        prior = Normal(torch.zeros(()), torch.tensor(prior_sigma, dtype=torch.float64))
        expected = (kl_divergence(Normal(layer.weight_mu, layer.weight_sigma), prior).sum()
                    + kl_divergence(Normal(layer.bias_mu, layer.bias_sigma), prior).sum())
        got = layer.kl()
    assert float(expected) > 1.0  # a non-trivial value
    assert float(got) == pytest.approx(float(expected), rel=1e-12)


def test_kl_vanishes_when_the_posterior_equals_the_prior():
    layer = _layer(3, 2, 0.5, seed=2)
    with torch.no_grad():
        layer.weight_mu.zero_()
        layer.bias_mu.zero_()
        rho = math.log(math.expm1(0.5))
        layer.weight_rho.fill_(rho)
        layer.bias_rho.fill_(rho)
        assert abs(float(layer.kl())) < 1e-12


def test_local_reparameterisation_matches_the_moments_of_weight_sampling():
    """Samples of the pre-activations have mean x mu^T + mu_b and variance x^2 sigma^2 + sigma_b^2,
    the moments of a = x w^T + b with the weights themselves sampled.

    n = 200000 samples: the means are checked to 5 standard errors
    (sqrt(var / n)), the variances to 5 standard errors (var sqrt(2 / n)).
    """
    layer = _layer(4, 3, 1.0, seed=3)
    n = 200_000
    x = torch.tensor([[0.8, -1.3, 0.4, 2.0]], dtype=torch.float64)
    with torch.no_grad():
        mu, ws = layer.weight_mu, layer.weight_sigma
        b, bs = layer.bias_mu, layer.bias_sigma
        mean = (x @ mu.t() + b)[0]
        var = (x.square() @ ws.square().t() + bs.square())[0]
        g = torch.Generator().manual_seed(4)
        local = layer(x.expand(n, -1), generator=g)
        w = mu + ws * torch.randn(n, *mu.shape, generator=g, dtype=torch.float64)
        bb = b + bs * torch.randn(n, *b.shape, generator=g, dtype=torch.float64)
        direct = torch.einsum("ni,noi->no", x.expand(n, -1), w) + bb
    for samples in (local, direct):
        se_mean = torch.sqrt(var / n)
        se_var = var * math.sqrt(2.0 / n)
        assert torch.all((samples.mean(0) - mean).abs() < 5 * se_mean)
        assert torch.all((samples.var(0) - var).abs() < 5 * se_var)


def test_supplied_noise_fixes_the_draw_and_broadcasts_one_input_over_n_rows():
    layer = _layer(2, 6, 1.0, seed=5)
    x = torch.tensor([[0.3, -0.7]], dtype=torch.float64)
    noise = torch.randn(4, 6, generator=torch.Generator().manual_seed(6), dtype=torch.float64)
    with torch.no_grad():
        a = layer(x, noise)
        rows = torch.cat([layer(x, noise[i:i + 1]) for i in range(4)])
        assert a.shape == (4, 6)
        assert torch.equal(a, layer(x, noise))
        assert torch.allclose(a, rows, rtol=0, atol=1e-15)
        assert torch.equal(layer(x, torch.zeros(1, 6)), layer.forward_mean(x))


def test_mean_of_n_feature_draws_approaches_the_mean_weight_features_as_n_grows():
    """|mean_N Phi_i(x) - Phi_mu(x)| shrinks like 1/sqrt(N) for N = 10, 100, 1000, 10000.

    The limit of the mean is E[Phi(x)], which differs from the features at the
    mean weights by a Jensen term of order sigma^2, while the Monte-Carlo error
    is of order sigma / sqrt(N).  At the default initial sigma that term is
    ~0.002, the error of N ~ 1000 draws; with sigma 10x smaller it is 100x
    smaller and the error falls by at least 2x per decade up to N = 10000
    (ideal: 3.2x).  Errors are RMS over 8 input points and all k = 10 features.
    """
    config = ControllerConfig(mode="sdmrac")
    net = FeatureNetwork(Architecture.from_config(config), 1.0, torch.Generator().manual_seed(7))
    with torch.no_grad():
        for layer in net.layers:
            for rho in (layer.weight_rho, layer.bias_rho):
                rho.copy_(torch.log(torch.expm1(0.1 * torch.nn.functional.softplus(rho))))
    g = torch.Generator().manual_seed(8)
    points = torch.linspace(-1.2, 1.2, 8, dtype=torch.float64)
    errors = []
    with torch.no_grad():
        for n in (10, 100, 1000, 10000):
            sq = []
            for i, phi in enumerate(points):
                x = torch.stack([phi, -1.5 * phi + 0.3]).reshape(1, 2)
                noises = [torch.randn(n, w, generator=g, dtype=torch.float64)
                          for w in net.noise_widths()]
                mean = net.features(x, noises).mean(0)
                sq.append((mean - net.mean_features(x)[0]).square())
            errors.append(float(torch.sqrt(torch.cat(sq).mean())))
    assert errors[0] > 1e-4  # the draws are really random
    for coarse, fine in zip(errors, errors[1:]):
        assert fine < 0.5 * coarse, errors
