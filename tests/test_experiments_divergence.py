"""A run that stops because the plant's state leaves its bound is a divergence, told apart from
a failure by stepping the plant model once more (checked against scipy's ODE solver)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cosim.experiments.divergence import BOUND, divergence
from fmu_plant.wing_rock import PAPER_WEIGHTS, PHI_LIMIT

H = 0.01


def _rows(phi: float, p: float, delta_a: float, t_last: float = 12.34) -> np.ndarray:
    data = np.zeros(2, dtype=[("time", "f8"), ("plant.phi", "f8"), ("plant.p", "f8"),
                              ("controller.delta_a", "f8")])
    data["time"] = [t_last - H, t_last]
    data["plant.phi"][-1], data["plant.p"][-1], data["controller.delta_a"][-1] = phi, p, delta_a
    return data


def _scipy_step(W, phi, p, u, h):
    def f(_, x):
        a, b = x
        return [b, u + W[0] + W[1] * a + W[2] * b + W[3] * abs(a) * b + W[4] * abs(b) * b + W[5] * a ** 3]
    return solve_ivp(f, (0.0, h), [phi, p], rtol=1e-11, atol=1e-12).y[:, -1]


def test_a_step_out_of_the_bound_is_a_divergence_with_the_state_it_reaches():
    phi, p, u = 9.9, 25.0, -80.0
    d = divergence(_rows(phi, p, u), H, {})
    expected = _scipy_step(PAPER_WEIGHTS, phi, p, u, H)
    assert expected[0] > PHI_LIMIT
    assert (d.phi, d.p) == pytest.approx(tuple(expected), rel=1e-6)
    assert d.time_s == 12.34 + H and d.bound == BOUND == "|phi| <= 10 rad, |p| <= 100 rad/s"
    assert "diverged at t = 12.35 s: phi = 10.1" in d.describe()


def test_the_run_s_plant_parameters_decide():
    # With the uncertainty scaled down the same step stays inside the bound.
    phi, p, u = 9.9, 9.0, -80.0
    W2 = {f"W{i}": 2 * w for i, w in enumerate(PAPER_WEIGHTS)}
    assert divergence(_rows(phi, p, u), H, W2) is not None
    assert _scipy_step([2 * w for w in PAPER_WEIGHTS], phi, p, u, H)[0] > PHI_LIMIT
    assert divergence(_rows(phi, p, u), H, {f"W{i}": 0.0 for i in range(6)}) is None
    assert _scipy_step([0.0] * 6, phi, p, u, H)[0] <= PHI_LIMIT


@pytest.mark.parametrize("phi,p,u", [(0.1, 0.0, 0.0), (9.9, 25.0, float("nan"))])
def test_a_stop_inside_the_bound_or_from_a_bad_control_is_a_failure(phi, p, u):
    assert divergence(_rows(phi, p, u), H, {}) is None


def test_no_rows_is_a_failure():
    assert divergence(_rows(0.0, 0.0, 0.0)[:0], H, {}) is None
