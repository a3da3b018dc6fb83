"""Robust adaptation: the gain kept at a swap, the robust modifications, correlated draws."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cosim.inprocess import run_inprocess
from fmu_common.scenarios import get_scenario
from fmu_controller.config import ConfigError, ControllerConfig
from fmu_controller.controller import build_controller
from fmu_controller.head_refit import feature_draws
from fmu_controller.learner import DeepFeatures
from fmu_controller.projection import integrate_projected, project

PAPER = get_scenario("paper")
H = 0.01
W_MAX, EPS = 2.0, 0.1
SMALL = {"hidden_sizes": "16,16", "features": 6, "train_interval": 1.0,
         "swap_error_ratio": 0.0}  # every round starts when due (the gain is what is tested)


# ---------------------------------------------------------------- the gain at a swap
def _loop_gain(learner, net, x_now, noises):
    """mean_j |Phibar(x_j)|^2 over the buffer points and the current state."""
    x = np.vstack([learner.buffer.data_x, np.reshape(x_now, (1, 2))])
    phibar = feature_draws(net, x, noises).mean(axis=1)
    return float(np.mean(np.sum(phibar * phibar, axis=1)))


@pytest.mark.parametrize("mode", ["dmrac", "sdmrac"])
def test_a_swap_keeps_the_adaptive_loops_gain_where_the_data_are(mode):
    """Gamma g mean_j |Phibar(x_j)|^2 is the same with the old features and the old g as with
    the new features and the new g, at every swap of a run (and g is 1 before the first)."""
    core = build_controller(ControllerConfig(mode=mode, **SMALL))
    learner = core.learner
    phi, p = PAPER.x0
    checked = 0
    for k in range(800):
        t = k * H
        r = PAPER.command(t)
        ev = core.evaluate(phi, p, r)
        g, old_net, rounds = learner.gain, learner.features.network, learner.stats()["train_count"]
        noises = [n.copy() for n in learner.features.noises]  # the step's draws (the swap's)
        assert core.advance(phi, p, r, H) is None
        if learner.stats()["train_count"] > rounds:  # the buffer as the swap saw it
            before = g * _loop_gain(learner, old_net, ev.x, noises)
            after = learner.gain * _loop_gain(learner, learner.features.network, ev.x, noises)
            assert after == pytest.approx(before, rel=1e-12)
            assert learner.gain != g
            checked += 1
        elif rounds == 0:
            assert learner.gain == 1.0
        # a simple stabilised plant stands in for the wing rock (the gain is what is tested)
        phi, p = phi + H * p, p + H * (ev.delta_a + 0.5)
    assert checked >= 5
    core.close()


@pytest.mark.parametrize("mode", ["dmrac", "sdmrac"])
def test_after_a_swap_the_learned_features_adapt_at_gamma_g_and_the_constant_at_gamma(mode):
    """One step of the law after swaps, by hand: W(h) - W = h Gamma s D Phibar with D =
    diag(g, ..., g, 1), inside the projection's inner ball."""
    gamma = 7.0
    core = build_controller(ControllerConfig(mode=mode, Gamma=gamma, **SMALL))
    for k in range(250):
        assert core.advance(0.3 + 0.001 * k, 0.1, 0.2, H) is None
    g = core.learner.gain
    assert core.learner.stats()["train_count"] >= 2 and 0.0 < g < 1.0
    ev = core.evaluate(0.2, -0.1, 0.0)
    W0, s = core.W.copy(), float(ev.e @ core.PB)
    assert core.advance(0.2, -0.1, 0.0, H) is None
    step = (core.W - W0) / (H * gamma * s)
    assert step[:-1] == pytest.approx(g * ev.phi_mean[:-1], rel=1e-9)
    assert step[-1] == pytest.approx(ev.phi_mean[-1], rel=1e-9) and ev.phi_mean[-1] == 1.0
    core.close()


def test_the_gain_is_part_of_the_learner_state():
    a = build_controller(ControllerConfig(mode="dmrac", **SMALL))
    run = lambda core, n: [core.advance(0.3, 0.1, 0.0, H) for _ in range(n)]  # noqa: E731
    run(a, 250)
    assert a.learner.gain != 1.0
    b = build_controller(ControllerConfig(mode="dmrac", **SMALL))
    b.set_state(a.get_state())
    assert b.learner.gain == a.learner.gain
    run(a, 150)
    run(b, 150)
    assert np.array_equal(a.W, b.W) and a.learner.gain == b.learner.gain
    a.close()
    b.close()


# ---------------------------------------------------------------- robust modifications
def test_a_leak_is_integrated_exactly_inside_the_ball():
    """W_dot = y - c W from W0: W(h) = W0 + (1 - e^{-c h}) (y / c - W0), by hand."""
    W0, y, c, h = np.array([0.3, -0.2]), np.array([1.0, 0.5]), 4.0, 0.05
    want = W0 + (1 - math.exp(-c * h)) * (y / c - W0)
    assert integrate_projected(W0, y, h, 20.0, EPS, c) == pytest.approx(want, abs=1e-15)
    assert np.array_equal(integrate_projected(W0, y, h, 20.0, EPS, 0.0), W0 + h * y)


def test_a_leak_near_the_bound_matches_scipy():
    theta0, y, c = np.array([1.8, 0.5, -0.2]), np.array([30.0, -10.0, 20.0]), 3.0
    sol = solve_ivp(lambda t, th: project(th, y - c * th, W_MAX, EPS), (0, 0.2), theta0,
                    method="DOP853", rtol=1e-12, atol=1e-12)
    got = integrate_projected(theta0, y, 0.2, W_MAX, EPS, c)
    assert got == pytest.approx(sol.y[:, -1], abs=1e-6)
    assert np.linalg.norm(got) <= W_MAX


@pytest.mark.parametrize("modification, leak", [
    ("none", lambda gamma, mu, s: 0.0),
    ("sigma", lambda gamma, mu, s: gamma * mu),
    ("e", lambda gamma, mu, s: gamma * mu * abs(s)),
])
def test_each_modification_adds_its_leak_to_the_law(modification, leak):
    """One step of oracle MRAC from W0 with a known error: W(h) is the closed form with
    c = 0, Gamma sigma or Gamma mu |e^T P B|."""
    gamma, mu = 10.0, 0.5
    core = build_controller(ControllerConfig(mode="mrac", Gamma=gamma, modification=modification,
                                             modification_gain=mu))
    assert core.advance(0.0, 0.0, 0.0, H) is None  # starts the reference model at 0
    W0 = np.array([0.4, 0.1, -0.3, 0.2, 0.05, 0.1])
    core.W = W0.copy()
    ev = core.evaluate(0.2, -0.1, 0.0)
    s = float(ev.e @ core.PB)
    y = gamma * s * ev.phi_mean
    c = leak(gamma, mu, s)
    want = W0 + H * y if c == 0.0 else W0 + (1 - math.exp(-c * H)) * (y / c - W0)
    assert core.advance(0.2, -0.1, 0.0, H) is None
    assert core.W == pytest.approx(want, abs=1e-15)


def test_an_unknown_modification_is_refused_by_name():
    with pytest.raises(ConfigError, match="modification = 'q'"):
        ControllerConfig(modification="q")
    with pytest.raises(ConfigError, match="modification_gain = -1"):
        ControllerConfig(modification_gain=-1.0)


def test_modifications_are_off_by_default():
    default, _ = run_inprocess(PAPER, H, {"mode": "mrac"}, stop_time=20.0)
    none, _ = run_inprocess(PAPER, H, {"mode": "mrac", "modification": "none",
                                       "modification_gain": 5.0}, stop_time=20.0)
    assert ControllerConfig().modification == "none" and np.array_equal(default, none)


# ---------------------------------------------------------------- correlated draws
def _features(tau: float, draws: int = 6) -> DeepFeatures:
    net = build_controller(ControllerConfig(mode="sdmrac", hidden_sizes="8", features=3)).learner.features.network
    return DeepFeatures(net, 4, (8, 3), draws, np.random.default_rng(7), tau)


def test_correlated_draws_are_standard_normal_with_the_ornstein_uhlenbeck_correlation():
    f = _features(0.05)
    rho = math.exp(-H / 0.05)
    series = []
    for _ in range(20000):
        f.resample(H)
        series.append(f.noises[0][0].copy())
        half = f.draws // 2
        assert np.array_equal(f.noises[0][half:2 * half], -f.noises[0][:half])  # still pairs
    x = np.array(series)[:, 0]
    assert abs(np.mean(x)) < 0.1 and abs(np.std(x) - 1.0) < 0.05  # each draw a posterior draw
    assert np.corrcoef(x[:-1], x[1:])[0, 1] == pytest.approx(rho, abs=0.02)


def test_without_a_correlation_time_the_draws_are_fresh_every_step():
    a, b = _features(0.0), _features(0.0)
    for _ in range(5):
        a.resample(H)
        b._fresh()
        assert np.array_equal(a._noise, b._noise)
    x = []
    for _ in range(4000):
        a.resample(H)
        x.append(a.noises[0][0, 0])
    assert abs(np.corrcoef(x[:-1], x[1:])[0, 1]) < 0.05
