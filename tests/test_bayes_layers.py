"""Bayesian layer math: closed-form KL, softplus, local reparameterisation statistics,
Monte-Carlo feature means."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.special import expit
from torch.distributions import Normal, kl_divergence

from fmu_controller.bayes_layers import (gaussian_kl, inverse_softplus, local_reparameterisation,
                                         softplus, softplus_and_slope)
from fmu_controller.config import ControllerConfig
from fmu_controller.network import Architecture, FeatureNetwork


@pytest.mark.parametrize("prior_sigma", [0.1, 1.0, 3.0])
def test_kl_equals_the_sum_of_torch_distributions_gaussian_kls(prior_sigma):
    rng = np.random.default_rng(1)
    mu = rng.normal(0.0, 0.7, 40)
    sigma = softplus(rng.uniform(-5.0, 0.5, 40))  # two decades of standard deviations
    prior = Normal(torch.zeros((), dtype=torch.float64), torch.tensor(prior_sigma, dtype=torch.float64))
    expected = float(kl_divergence(Normal(torch.from_numpy(mu), torch.from_numpy(sigma)), prior).sum())
    assert expected > 1.0  # a non-trivial value
    assert gaussian_kl(mu, sigma, prior_sigma) == pytest.approx(expected, rel=1e-12)


def test_kl_vanishes_when_the_posterior_equals_the_prior():
    assert abs(gaussian_kl(np.zeros(6), np.full(6, 0.5), 0.5)) < 1e-12


def test_softplus_its_slope_and_inverse_against_closed_forms_over_the_whole_range():
    rho = np.concatenate([np.linspace(-40.0, 40.0, 801), [100.0, 700.0, 800.0]])
    sigma, slope = softplus_and_slope(rho)
    np.testing.assert_allclose(sigma, np.logaddexp(0.0, rho), rtol=1e-13, atol=0)
    np.testing.assert_allclose(slope, expit(rho), rtol=1e-12, atol=0)
    assert np.isfinite(sigma).all() and sigma[-1] == 800.0
    for s in (1e-6, 0.01, 1.0, 30.0):
        assert float(softplus(np.array([inverse_softplus(s)]))[0]) == pytest.approx(s, rel=1e-12)


def test_local_reparameterisation_matches_the_moments_of_weight_sampling():
    """Samples of the pre-activations have mean x mu^T + mu_b and variance x^2 sigma^2 + sigma_b^2,
    the moments of a = x w^T + b with the weights themselves sampled.

    n = 200000 samples: the means are checked to 5 standard errors
    (sqrt(var / n)), the variances to 5 standard errors (var sqrt(2 / n)).
    """
    rng = np.random.default_rng(3)
    mu, b = rng.normal(0, 0.7, (4, 3)), rng.normal(0, 0.7, 3)  # (in, out)
    ws, bs = softplus(rng.uniform(-5, 0.5, (4, 3))), softplus(rng.uniform(-5, 0.5, 3))
    n = 200_000
    x = np.array([[0.8, -1.3, 0.4, 2.0]])
    mean = (x @ mu + b)[0]
    var = ((x * x) @ ws ** 2 + bs ** 2)[0]
    local, _ = local_reparameterisation(np.repeat(x, n, 0), mu, ws ** 2, b, bs ** 2,
                                        rng.standard_normal((n, 3)))
    w = mu + ws * rng.standard_normal((n, 4, 3))
    direct = np.einsum("i,nio->no", x[0], w) + b + bs * rng.standard_normal((n, 3))
    for samples in (local, direct):
        assert np.all(np.abs(samples.mean(0) - mean) < 5 * np.sqrt(var / n))
        assert np.all(np.abs(samples.var(0) - var) < 5 * var * math.sqrt(2.0 / n))


def test_supplied_noise_fixes_the_draw_and_broadcasts_one_input_over_n_rows():
    rng = np.random.default_rng(5)
    mu, b = rng.normal(size=(2, 6)), rng.normal(size=6)
    var, var_b = rng.uniform(0.01, 1, (2, 6)), rng.uniform(0.01, 1, 6)
    x = np.array([[0.3, -0.7]])
    noise = rng.standard_normal((4, 6))
    a, _ = local_reparameterisation(x, mu, var, b, var_b, noise)
    rows = np.concatenate([local_reparameterisation(x, mu, var, b, var_b, noise[i:i + 1])[0]
                           for i in range(4)])
    assert a.shape == (4, 6)
    np.testing.assert_allclose(a, rows, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(
        local_reparameterisation(x, mu, var, b, var_b, np.zeros((1, 6)))[0], x @ mu + b)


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
    net = FeatureNetwork(Architecture.from_config(config), 1.0, np.random.default_rng(7))
    net.rho[...] = [inverse_softplus(0.1 * s) for s in softplus(net.rho)]
    rng = np.random.default_rng(8)
    inference = net.inference()
    errors = []
    for n in (10, 100, 1000, 10000):
        sq = []
        for phi in np.linspace(-1.2, 1.2, 8):
            x = np.array([[phi, -1.5 * phi + 0.3]])
            noises = [rng.standard_normal((n, w)) for w in net.noise_widths()]
            sq.append((inference(x, noises).mean(0) - net.mean_features(x)[0]) ** 2)
        errors.append(float(np.sqrt(np.mean(sq))))
    assert errors[0] > 1e-4  # the draws are really random
    for coarse, fine in zip(errors, errors[1:]):
        assert fine < 0.5 * coarse, errors
