"""Measured training targets: Delta estimated from the roll rate and the commands over a window."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

from fmu_controller.config import ControllerConfig
from fmu_controller.learner import DeepLearner
from cosim.inprocess import run_inprocess, visited_model_error
from fmu_common.scenarios import get_scenario
from fmu_plant import wing_rock

W_STAR = wing_rock.PAPER_WEIGHTS
H = 0.01


def _trajectory(n: int, seed: int = 0):
    """``n`` steps of the wing-rock plant under random held commands: states, commands, and the
    dense solution of an independent integrator (scipy, rtol 1e-12) for the true Delta."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(-3.0, 3.0, n)
    x = [np.array([0.3, -0.5])]
    pieces = []
    for k in range(n):
        sol = solve_ivp(lambda t, s, a=u[k]: [s[1], a + wing_rock.uncertainty(W_STAR, *s)],
                        (0.0, H), x[-1], rtol=1e-12, atol=1e-12, dense_output=True)
        pieces.append(sol.sol)
        x.append(sol.y[:, -1])
    return np.array(x), u, pieces


def _mean_delta(pieces, first: int, last: int) -> float:
    """Time average of Delta(x(t)) over steps first .. last - 1, by quadrature."""
    total = sum(quad(lambda t, s=s: wing_rock.uncertainty(W_STAR, *s(t)), 0.0, H, epsabs=1e-13)[0]
                for s in pieces[first:last])
    return total / (H * (last - first))


@pytest.mark.parametrize("window", [0.01, 0.05])
def test_a_measured_target_is_the_time_average_of_delta_over_its_window(window):
    learner = DeepLearner(ControllerConfig(mode="dmrac", hidden_sizes="8", features=3,
                                           targets="measured", target_window=window,
                                           train_interval=1e6, eps_tol=0.0))  # every sample its own point
    x, u, pieces = _trajectory(30)
    n = round(window / H)
    points = []
    for k in range(30):  # the controller's call: state at the step's start, its command, h
        before = learner.buffer.size
        learner.observe((k + 1) * H, x[k], 0.0, np.zeros(4), u[k], H)
        points.append(learner.buffer.size - before)
    # the first point needs n steps and the state after them, so it comes at observe n + 1
    assert learner.buffer.size >= 1 and points[:n] == [0] * n
    first_y, first_x = learner.buffer.y[0], learner.buffer.x[0]
    assert first_y == pytest.approx(_mean_delta(pieces, 0, n), abs=1e-9)
    np.testing.assert_allclose(first_x, x[:n + 1].mean(axis=0), rtol=0, atol=1e-15)


def test_measured_targets_feed_the_buffer_and_survive_a_state_round_trip():
    config = ControllerConfig(mode="dmrac", hidden_sizes="8", features=3, targets="measured",
                              target_window=0.05, train_interval=1e6, eps_tol=0.0)
    a, b = DeepLearner(config), DeepLearner(config)
    x, u, _ = _trajectory(20, seed=3)
    for k in range(12):
        a.observe((k + 1) * H, x[k], 0.0, np.zeros(4), u[k], H)
    b.set_state(a.get_state())  # the window's pending steps are part of the state
    for k in range(12, 20):
        a.observe((k + 1) * H, x[k], 0.0, np.zeros(4), u[k], H)
        b.observe((k + 1) * H, x[k], 0.0, np.zeros(4), u[k], H)
    assert a.buffer.size == b.buffer.size > 8
    np.testing.assert_array_equal(a.buffer.y, b.buffer.y)
    np.testing.assert_array_equal(a.buffer.x, b.buffer.x)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["dmrac", "sdmrac"])
def test_training_makes_the_model_better_over_the_visited_states(mode):
    """The issue's measure on 40 s of the paper run: the final model's error over the visited
    states falls to at most 0.67x the same controller's without training rounds."""
    scenario = get_scenario("paper")
    errors = {}
    for name, settings in (("trained", {}), ("untrained", {"train_interval": 1e6})):
        _, info = run_inprocess(scenario, 0.01, {"mode": mode, "seed": 0, **settings},
                                stop_time=40.0, probe=visited_model_error)
        errors[name] = info["probe"]
    assert errors["trained"] <= 0.67 * errors["untrained"], errors
