"""Training: the hand-written gradient and Adam against torch autograd and torch.optim.Adam."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from fmu_controller.config import ControllerConfig
from fmu_controller.modes import DEEP_MODES
from fmu_controller.network import Architecture, FeatureNetwork, Objective
from fmu_controller.normals import StandardNormals
from fmu_controller.training_round import Adam, objective, train_round
from tests import torch_reference

SMALL = {"hidden_sizes": "16,24", "features": 6}


def _net(mode: str, activation: str = "tanh", dtype=np.float64, seed: int = 1) -> FeatureNetwork:
    config = ControllerConfig.from_values({**SMALL, "mode": mode, "activation": activation})
    net = FeatureNetwork(Architecture.from_config(config), 0.7, np.random.default_rng(seed),
                         dtype=dtype)
    if net.arch.bayesian:  # standard deviations over two decades, not all at their start value
        net.rho[...] = np.random.default_rng(seed + 1).uniform(-6.0, -1.0, net.rho.size)
    return net


def _batch(net: FeatureNetwork, batch: int = 40, seed: int = 2):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.5, 1.5, (batch, 2))
    y = np.sin(2.0 * x[:, 0]) + x[:, 0] * x[:, 1]
    noises = [rng.standard_normal((batch, w)) for w in net.noise_widths()]
    return x, y, noises


def _named(net: FeatureNetwork, flat: np.ndarray) -> dict[str, np.ndarray]:
    """A flat vector laid out like ``net.theta`` (e.g. the gradient), by parameter name."""
    return FeatureNetwork(net.arch, net.prior_sigma, theta=flat).state_arrays()


OBJECTIVES = {"sdmrac": Objective(nll_scale=0.5 / 0.3 ** 2, kl_scale=1.0 / 30),
              "dmrac": Objective(nll_scale=1.0, l2_weight=1e-3)}


@pytest.mark.parametrize("mode", DEEP_MODES)
@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_loss_and_gradient_equal_torch_autograd_to_1e_12(mode, activation):
    net = _net(mode, activation)
    x, y, noises = _batch(net)
    loss = net.loss_and_gradient(x, y, noises, OBJECTIVES[mode])
    ref_loss, ref_grad = torch_reference.gradient(net, x, y, noises, OBJECTIVES[mode])
    assert loss == pytest.approx(ref_loss, rel=1e-12)
    got = _named(net, net.grad)
    assert got.keys() == ref_grad.keys()
    for name, g in ref_grad.items():
        assert np.abs(g).max() > 0, name  # every parameter really gets a gradient
        np.testing.assert_allclose(got[name], g, rtol=0, atol=1e-12 * max(1.0, np.abs(g).max()),
                                   err_msg=name)


@pytest.mark.parametrize("mode", DEEP_MODES)
def test_float32_gradient_agrees_with_float64_to_float32_precision(mode):
    wide, narrow = _net(mode), _net(mode, dtype=np.float32)
    assert narrow.theta.dtype == np.float32
    np.testing.assert_allclose(narrow.theta, wide.theta, rtol=1e-7)
    x, y, noises = _batch(wide)
    loss64 = wide.loss_and_gradient(x, y, noises, OBJECTIVES[mode])
    loss32 = narrow.loss_and_gradient(x.astype(np.float32), y.astype(np.float32),
                                      [e.astype(np.float32) for e in noises], OBJECTIVES[mode])
    assert narrow.grad.dtype == np.float32
    assert loss32 == pytest.approx(loss64, rel=1e-5)
    scale = np.abs(wide.grad).max()
    assert np.abs(narrow.grad - wide.grad).max() < 1e-4 * scale


def test_adam_equals_torch_optim_adam_over_many_steps():
    rng = np.random.default_rng(3)
    theta = rng.normal(size=50)
    ours, adam = theta.copy(), Adam(50, 0.01)
    param = torch.tensor(theta, requires_grad=True)
    ref = torch.optim.Adam([param], lr=0.01)
    for _ in range(200):
        g = rng.normal(size=50) * rng.uniform(0.0, 3.0)
        adam.step(ours, g)
        param.grad = torch.from_numpy(g.copy())
        ref.step()
    np.testing.assert_allclose(ours, param.detach().numpy(), rtol=0, atol=1e-13)
    assert np.abs(ours - theta).max() > 0.1  # it moved


def test_adam_state_round_trips_and_copies_are_independent():
    rng = np.random.default_rng(4)
    adam, theta = Adam(10, 0.1), rng.normal(size=10)
    adam.step(theta, rng.normal(size=10))
    twin = Adam(10, 0.1)
    twin.load_state_arrays(adam.state_arrays())
    copy = adam.copy()
    g = rng.normal(size=10)
    a, b, c = theta.copy(), theta.copy(), theta.copy()
    for opt, t in ((adam, a), (twin, b), (copy, c)):
        opt.step(t, g)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)
    assert copy.step_count == adam.step_count == 2
    with pytest.raises(ValueError, match="11 parameters"):
        Adam(11, 0.1).load_state_arrays(adam.state_arrays())


@pytest.mark.slow
@pytest.mark.parametrize("mode", DEEP_MODES)
@pytest.mark.parametrize("points", [12, 40])
@pytest.mark.parametrize("path", ["kernel", "numpy"])
def test_a_whole_float64_round_equals_torch_training_with_the_same_draws(monkeypatch, mode,
                                                                          points, path):
    """train_round's minibatches and noise come from the round's rng in a fixed order (the
    whole buffer while it has at most batch_size = 16 points, else 16 indices drawn with
    replacement, then the noise, fmu_controller.normals); replaying them through the torch reference and
    torch.optim.Adam gives the same network, on the C kernel's path and on the numpy
    reference's (SDMRAC_KERNEL=numpy)."""
    if path == "numpy":
        monkeypatch.setenv("SDMRAC_KERNEL", "numpy")
    config = ControllerConfig.from_values({**SMALL, "mode": mode, "training_precision": "float64",
                                           "train_steps": 30, "batch_size": 16,
                                           "learning_rate": 0.01, "prior_sigma": 0.7})
    net = _net(mode)
    start = net.copy()
    x, y, _ = _batch(net, batch=points)
    mean_loss = train_round(net, Adam(net.size, 0.01), x, y, config, np.random.default_rng(9))

    params = torch_reference.parameters(start)
    opt = torch.optim.Adam(list(params.values()), lr=0.01)
    rng = np.random.default_rng(9)
    weights = objective(config, len(y), start.arch.bayesian)
    widths, losses = start.noise_widths(), []
    rows = min(points, 16)
    for _ in range(30):
        idx = np.arange(points) if points <= 16 else rng.integers(len(y), size=16)
        flat = np.empty(rows * sum(widths))
        if widths:  # the normals' numpy reference (the kernel's agree to a few ulp)
            StandardNormals(rng).reference(flat)
        noises = np.split(flat, np.cumsum([rows * w for w in widths])[:-1]) if widths else []
        noises = [e.reshape(rows, w) for e, w in zip(noises, widths)]
        opt.zero_grad()
        value = torch_reference.loss(start, params, x[idx], y[idx], noises, weights)
        value.backward()
        opt.step()
        losses.append(float(value.detach()))
    assert mean_loss == pytest.approx(np.mean(losses), rel=1e-10)
    trained = net.state_arrays()
    for name, p in params.items():
        np.testing.assert_allclose(trained[name], p.detach().numpy(), rtol=0, atol=1e-10,
                                   err_msg=name)
    assert max(np.abs(trained[n] - v).max() for n, v in start.state_arrays().items()) > 0.05
