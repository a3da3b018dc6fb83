"""The output-weight refit at a training swap: closed form, the learner's swap, no jump in a run."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import null_space

from cosim.inprocess import run_inprocess
from fmu_common.scenarios import get_scenario
from fmu_controller.config import ControllerConfig
from fmu_controller.head_refit import REFIT_RIDGE, feature_draws, refit_weights
from fmu_controller.learner import DeepLearner
from fmu_controller.modes import DEEP_MODES

PAPER = get_scenario("paper")
SMALL = {"hidden_sizes": "16,16", "features": 6, "train_steps": 20, "batch_size": 32,
         "targets": "mrgen"}  # the tests give the targets


def _reference_refit(targets, new_draws, old_now, new_now, W, rho):
    """The constrained ridge problem solved independently: every draw is a row of a least-
    squares problem; the constraint's solutions are d = d_p + N z (N spans the null space of
    a^T), and z comes from lstsq."""
    m, k, n = new_draws.shape
    rows = new_draws.reshape(m * k, n)
    targets = np.repeat(targets, k)
    a, s = new_now, float((old_now - new_now) @ W)
    d_p = a * s / float(a @ a)
    N = null_space(a[None, :])
    lhs = np.vstack([rows / np.sqrt(m * k), np.sqrt(rho) * np.eye(n)])
    rhs = np.concatenate([(targets - rows @ W) / np.sqrt(m * k), np.zeros(n)])
    z = np.linalg.lstsq(lhs @ N, rhs - lhs @ d_p, rcond=None)[0]
    return W + d_p + N @ z


@pytest.mark.parametrize("m,draws", [(1, 1), (7, 1), (40, 1), (7, 5), (40, 5)])
def test_refit_equals_the_null_space_least_squares_solution_and_meets_the_constraint(m, draws):
    rng = np.random.default_rng(m + draws)
    n = 7
    y, new = rng.normal(size=m), rng.normal(size=(m, draws, n))
    old_now, new_now, W = rng.normal(size=n), rng.normal(size=n), rng.normal(size=n)
    got = refit_weights(y, new, old_now, new_now, W, rho=0.3)
    np.testing.assert_allclose(got, _reference_refit(y, new, old_now, new_now, W, 0.3),
                               rtol=0, atol=1e-12)
    assert abs(float(new_now @ got) - float(old_now @ W)) < 1e-12


def test_refit_penalises_the_spread_of_the_new_draws():
    """Per point the data term is the mean's squared error plus W'^T C W' (C the draws'
    covariance): with the same mean features, scattered draws give a W' of smaller spread."""
    rng = np.random.default_rng(4)
    m, k, n = 30, 5, 6
    mean = rng.normal(size=(m, n))
    scatter = rng.normal(size=(m, k, n))
    scatter -= scatter.mean(axis=1, keepdims=True)
    W = rng.normal(size=n)
    tight = refit_weights(mean @ W, mean[:, None, :] + 1e-6 * scatter, mean[0], mean[0], W)
    wide = refit_weights(mean @ W, mean[:, None, :] + scatter, mean[0], mean[0], W)
    np.testing.assert_allclose(tight, W, atol=1e-9)  # the mean is reproduced already
    spread = lambda w: float(np.mean((scatter @ w) ** 2))
    assert spread(wide) < 0.5 * spread(tight)


def test_refit_without_data_is_the_smallest_change_that_meets_the_constraint():
    rng = np.random.default_rng(1)
    old_now, new_now, W = rng.normal(size=5), rng.normal(size=5), rng.normal(size=5)
    got = refit_weights(np.zeros(0), np.zeros((0, 5, 5)), old_now, new_now, W)
    s = float((old_now - new_now) @ W)
    np.testing.assert_allclose(got, W + new_now * s / float(new_now @ new_now), atol=1e-12)


def test_refit_that_reproduces_already_is_the_old_weights():
    rng = np.random.default_rng(2)
    f, W = rng.normal(size=(30, 6)), rng.normal(size=6)
    np.testing.assert_allclose(refit_weights(f @ W, f[:, None, :], f[0], f[0], W), W, atol=1e-12)


@pytest.mark.parametrize("mode", DEEP_MODES)
@pytest.mark.parametrize("precision, atol", [("float64", 1e-14), ("float32", 1e-6)])
def test_feature_draws_are_the_controllers_draws(mode, precision, atol):
    """To rounding: float32 products of many rows round differently from those of one state."""
    learner = DeepLearner(ControllerConfig.from_values({**SMALL, "mode": mode,
                                                        "training_precision": precision}))
    f = learner.features
    xs = np.array([[0.3, -0.4], [-1.0, 2.0], [0.0, 0.0]])
    got = feature_draws(f.network, xs, f.noises)
    assert got.shape == (3, f.draws, f.size) and got.dtype == np.float64
    for row, (phi, p) in zip(got, xs):
        np.testing.assert_allclose(row, f.features(phi, p), rtol=0, atol=atol)
    assert feature_draws(f.network, xs[:0], f.noises).shape == (0, f.draws, f.size)


@pytest.mark.parametrize("mode", DEEP_MODES)
def test_swap_keeps_u_ad_mean_at_the_current_state_and_fits_the_stored_targets(mode):
    learner = DeepLearner(ControllerConfig.from_values({**SMALL, "mode": mode,
                                                        "train_interval": 1.0}))
    rng = np.random.default_rng(5)
    W = rng.uniform(-1.0, 1.0, learner.features.size)
    delta = lambda x: 1.0 + 0.5 * x[0] - 0.3 * abs(x[0]) * x[1]  # a target the old model misses
    for x in rng.uniform(-1.5, 1.5, (300, 2)):
        assert learner.observe(0.5, x, delta(x), W) is None
    f = learner.features
    x_now = np.array([0.4, -0.7])
    before_now = f.features(*x_now).mean(axis=0)
    before_data = np.array([f.features(*x).mean(axis=0) for x in learner.buffer.data_x])
    new_w = learner.observe(1.0, x_now, 0.0, W)  # the round due at t = 1 s
    assert new_w is not None and learner.stats()["train_count"] == 1
    after_now = f.features(*x_now).mean(axis=0)  # same draws, new network
    after_draws = feature_draws(f.network, learner.buffer.data_x, f.noises)  # the fitted rows
    after_data = after_draws.mean(axis=1)
    assert not np.allclose(after_data, before_data)  # the features did change
    assert abs(float(after_now @ new_w) - float(before_now @ W)) < 1e-12
    targets = learner.buffer.y
    expected = _reference_refit(targets, after_draws, before_now, after_now, W, REFIT_RIDGE)
    np.testing.assert_allclose(new_w, expected, rtol=0, atol=1e-10)
    before_error = np.sqrt(np.mean((before_data @ W - targets) ** 2))
    after_error = np.sqrt(np.mean((after_data @ new_w - targets) ** 2))
    assert after_error < 0.95 * before_error  # nearer the stored data (the ridge limits the step)
    learner.close()


@pytest.mark.parametrize("mode", DEEP_MODES)
def test_u_ad_mean_changes_by_at_most_0_1_per_step_through_six_swaps(mode):
    data, info = run_inprocess(PAPER, 0.01, {"mode": mode, "seed": 0}, stop_time=30.0)
    assert info["train_count"] == 6  # at t = 5, 10, .., 30 s
    step = np.abs(np.diff(data["controller.u_ad_mean"]))
    assert step.max() <= 0.1
    assert step[info["timings"]["trained"]].max() <= 0.05  # the swap steps themselves


@pytest.mark.parametrize("mode", DEEP_MODES)
def test_w_stays_in_the_projection_ball_through_swaps(mode):
    data, info = run_inprocess(PAPER, 0.01, {"mode": mode, "seed": 0, "W_max": 0.5,
                                             "swap_error_ratio": 0.0},  # rounds start when due
                               stop_time=30.0)
    assert info["train_count"] == 6
    norms = data["controller.W_norm"]
    assert norms.max() <= 0.5 * (1 + 1e-12)
    assert norms.max() > 0.5 * 0.99  # the bound is reached: the test exercises it


def test_swap_at_a_non_finite_state_is_a_rejected_round_and_the_features_stay():
    learner = DeepLearner(ControllerConfig.from_values({**SMALL, "mode": "dmrac",
                                                        "train_interval": 1.0}))
    W = np.linspace(-1.0, 1.0, learner.features.size)
    for x in np.random.default_rng(3).uniform(-1.0, 1.0, (50, 2)):
        learner.observe(0.5, x, 1.0, W)
    net_before = learner.features.network
    assert learner.observe(1.0, np.array([np.nan, 0.0]), 1.0, W) is None
    assert learner.stats()["train_rejected"] == 1 and learner.stats()["train_count"] == 0
    assert learner.features.network is net_before
    warnings = [text for level, text in learner.drain_messages() if level == "warning"]
    assert any("refitted output weights are not finite" in w for w in warnings)
