"""The training step in C (fmu_controller/native/training.c) against the numpy reference."""
from __future__ import annotations

import numpy as np
import pytest

from fmu_controller import kernel
from fmu_controller.config import ControllerConfig
from fmu_controller.modes import DEEP_MODES
from fmu_controller.network import Architecture, FeatureNetwork, Objective
from fmu_controller.training_kernel import TrainingKernel
from fmu_controller.training_round import Adam, train_round, training_rng

pytestmark = pytest.mark.skipif(kernel.library() is None, reason="no C kernel on this machine")

OBJECTIVES = {"sdmrac": Objective(nll_scale=0.5 / 0.3 ** 2, kl_scale=1e-4 / 30),
              "dmrac": Objective(nll_scale=1.0, l2_weight=1e-4)}
#: Relative tolerance of loss and gradient per precision (float32: a few ulp per product).
TOLERANCE = {np.float32: 1e-6, np.float64: 1e-13}


def _net(mode: str, activation: str, dtype, hidden: str = "100,200", features: int = 10):
    config = ControllerConfig.from_values({"mode": mode, "activation": activation,
                                           "hidden_sizes": hidden, "features": features})
    net = FeatureNetwork(Architecture.from_config(config), 0.7, np.random.default_rng(1),
                         dtype=dtype)
    if net.arch.bayesian:  # standard deviations over two decades, not all at their start value
        net.rho[...] = np.random.default_rng(3).uniform(-6.0, 1.0, net.rho.size)
    return net


def _batch(net: FeatureNetwork, batch: int, seed: int = 2, scale: float = 1.5):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-scale, scale, (batch, 2)).astype(net.dtype)
    y = (np.sin(2.0 * x[:, 0]) + x[:, 0] * x[:, 1]).astype(net.dtype)
    widths = net.noise_widths()
    noise = rng.standard_normal(batch * sum(widths)).astype(net.dtype)
    noises = np.split(noise, np.cumsum([batch * w for w in widths])[:-1]) if widths else []
    return x, y, noise, [e.reshape(batch, w) for e, w in zip(noises, widths)]


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("activation", ["tanh", "relu"])
@pytest.mark.parametrize("mode", DEEP_MODES)
@pytest.mark.parametrize("shape", [("100,200", 10, 30, 1.5), ("7,13,5", 3, 1, 1.5),
                                   ("", 9, 17, 1.5), ("12,9", 5, 11, 300.0)])
def test_loss_and_gradient_equal_the_numpy_reference(mode, activation, dtype, shape):
    """The paper network and other widths, inputs from the data's range to far beyond it
    (where tanh saturates in float32)."""
    hidden, features, batch, scale = shape
    net = _net(mode, activation, dtype, hidden, features)
    x, y, noise, noises = _batch(net, batch, scale=scale)
    ref_loss = net.loss_and_gradient(x, y, noises, OBJECTIVES[mode])
    ref_grad = net.grad.copy()
    net.grad[...] = np.nan  # every entry must be written
    loss = TrainingKernel(net).loss_and_gradient(x, y, noise, noises, OBJECTIVES[mode])
    # the rounding of f(x) is relative to y, the loss and gradients scale with y - f(x)
    condition = max(1.0, float(np.sqrt(OBJECTIVES[mode].nll_scale * np.mean(y * y) / ref_loss)))
    tol = TOLERANCE[dtype] * condition
    assert loss == pytest.approx(ref_loss, rel=tol)
    assert np.isfinite(net.grad).all()
    scale = np.abs(ref_grad).max()
    assert scale > 0
    np.testing.assert_allclose(net.grad, ref_grad, rtol=0, atol=tol * scale)
    assert np.linalg.norm(net.grad - ref_grad) <= tol * np.linalg.norm(ref_grad)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_a_rho_outside_the_kernels_range_is_computed_by_the_reference(dtype):
    net = _net("sdmrac", "tanh", dtype, "6", 4)
    net.rho[3] = -1000.0  # exp(rho) is not a normal number in either precision
    x, y, noise, noises = _batch(net, 5)
    with np.errstate(all="ignore"):  # sigma = 0: the reference's loss is infinite
        ref_loss = net.loss_and_gradient(x, y, noises, OBJECTIVES["sdmrac"])
        ref_grad = net.grad.copy()
        net.grad[...] = 0.0
        loss = TrainingKernel(net).loss_and_gradient(x, y, noise, noises, OBJECTIVES["sdmrac"])
    assert not np.isfinite(ref_loss)
    np.testing.assert_array_equal(loss, ref_loss)
    np.testing.assert_array_equal(net.grad, ref_grad)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_adam_steps_equal_the_numpy_reference(dtype):
    net = _net("sdmrac", "tanh", dtype, "5", 3)
    rng = np.random.default_rng(4)
    ours, ref = Adam(net.size, 0.01, dtype), Adam(net.size, 0.01, dtype)
    theta = net.theta.copy()
    compiled = TrainingKernel(net)
    for _ in range(3):
        net.grad[...] = rng.normal(scale=rng.uniform(1e-6, 10.0, net.size))
        compiled.adam_step(ours)
        ref.step(theta, net.grad)
    assert ours.step_count == ref.step_count == 3
    tol = 1e-6 if dtype == np.float32 else 1e-15
    change = np.abs(theta - _net("sdmrac", "tanh", dtype, "5", 3).theta).max()
    # the updates agree to tol, each parameter is rounded to its precision
    np.testing.assert_allclose(net.theta, theta, rtol=2 * np.finfo(dtype).eps, atol=tol * change)
    # exp_avg sums gradients of either sign: its rounding is relative to the largest
    np.testing.assert_allclose(ours.exp_avg, ref.exp_avg, rtol=0,
                               atol=tol * np.abs(ref.exp_avg).max())
    np.testing.assert_allclose(ours.exp_avg_sq, ref.exp_avg_sq, rtol=tol, atol=0)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("mode", DEEP_MODES)
@pytest.mark.parametrize("points", [30, 150])
def test_a_whole_round_ends_close_to_the_reference(monkeypatch, mode, dtype, points):
    """The paper network, a default round (100 steps; the whole buffer, or drawn minibatches
    for more than batch_size points): the kernel's parameters end within the float32
    rounding of the reference's, amplified by 100 Adam steps."""
    config = ControllerConfig.from_values({"mode": mode, "training_precision":
                                           np.dtype(dtype).name})
    net = _net(mode, "tanh", dtype)
    x, y, _, _ = _batch(net, points)
    ref_net, ref_opt = net.copy(), Adam(net.size, config.learning_rate, dtype)
    opt = Adam(net.size, config.learning_rate, dtype)
    loss = train_round(net, opt, x, y, config, training_rng(5, 1))
    monkeypatch.setenv(kernel.ENVIRONMENT, "numpy")
    ref_loss = train_round(ref_net, ref_opt, x, y, config, training_rng(5, 1))
    tol = 1e-4 if dtype == np.float32 else 1e-10
    assert loss == pytest.approx(ref_loss, rel=tol)
    start = _net(mode, "tanh", dtype).theta
    moved = np.abs(ref_net.theta - start).max()
    assert np.abs(net.theta - ref_net.theta).max() <= tol * 10 * moved
    assert np.linalg.norm(net.theta - ref_net.theta) <= tol * np.linalg.norm(ref_net.theta - start)
    assert opt.step_count == ref_opt.step_count == config.train_steps
