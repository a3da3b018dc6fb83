"""The plant FMU integrates the wing-rock model to 1e-6 of a tight scipy reference.

Open-loop wing rock is unstable, so an input replayed open loop would amplify
any difference; both the FMU and the reference are closed with the same
stabilising law u = -4 phi - 2 p + excitation_k, each from its own state.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fmu_common.regressor import wing_rock_regressor
from fmu_controller.basis import WingRockBasis
from fmu_plant import wing_rock
from tests.fmi_driver import Driven

HORIZON = 10.0
TOLERANCE = 1e-6


def _reference(W, x0, h, excitation):
    """Closed loop integrated by DOP853 (rtol 1e-12) interval by interval with u held."""
    x = np.array(x0, float)
    out = [x.copy()]
    for ex in excitation:
        u = -4.0 * x[0] - 2.0 * x[1] + ex
        sol = solve_ivp(lambda t, y: wing_rock.derivative(W, y[0], y[1], u), (0.0, h), x,
                        method="DOP853", rtol=1e-12, atol=1e-14)
        x = sol.y[:, -1]
        out.append(x.copy())
    return np.array(out)


@pytest.mark.parametrize("h", [0.01, 0.05])
@pytest.mark.parametrize("trial", range(3))
def test_plant_fmu_matches_scipy_in_closed_loop(fmus, h, trial):
    rng = np.random.default_rng(100 + trial)
    W = tuple(np.array(wing_rock.PAPER_WEIGHTS) * (1.0 + 0.3 * rng.standard_normal(6)))
    x0 = (0.3 * rng.standard_normal(), 0.3 * rng.standard_normal())
    n = round(HORIZON / h)
    excitation = 3.0 * rng.standard_normal(n)  # large enough that phi and p change sign often
    ref = _reference(W, x0, h, excitation)

    plant = Driven(fmus["plant"], parameters={**{f"W{i}": W[i] for i in range(6)},
                                              "phi0": x0[0], "p0": x0[1]})
    states = [plant.get("phi", "p")]
    for k in range(n):
        phi, p = states[-1]
        plant.set(delta_a=-4.0 * phi - 2.0 * p + excitation[k])
        plant.step(k * h, h)
        states.append(plant.get("phi", "p"))
    plant.close()
    states = np.array(states)
    sign_changes = np.count_nonzero(np.diff(np.sign(states), axis=0))
    assert sign_changes > 20, "the test must cross the kinks of |phi| and |p|"
    assert np.abs(states - ref).max() < TOLERANCE


def test_kink_splitting_beats_plain_rk4_at_the_same_step():
    """Splitting substeps at phi = 0 and p = 0 restores 4th order across the kinks."""
    rng = np.random.default_rng(7)
    W = wing_rock.PAPER_WEIGHTS
    h, n = 0.05, 200
    excitation = 3.0 * rng.standard_normal(n)
    ref = _reference(W, (0.1, -0.2), h, excitation)

    def run(step_fn):
        x = (0.1, -0.2)
        out = [x]
        for ex in excitation:
            x = step_fn(x, -4.0 * x[0] - 2.0 * x[1] + ex)
            out.append(x)
        return np.abs(np.array(out) - ref).max()

    def plain(x, u):
        phi, p = x
        for _ in range(10):
            phi, p, _, _ = wing_rock._rk4(W, phi, p, u, h / 10)
        return phi, p

    split = run(lambda x, u: wing_rock.integrate(W, *x, u, h, max_step=h / 10))
    assert split < 1e-9
    assert split < run(plain) / 10


def test_uncertainty_and_the_oracle_basis_are_the_one_regressor():
    rng = np.random.default_rng(1)
    for _ in range(20):
        phi, p = (float(v) for v in rng.standard_normal(2))
        W = rng.standard_normal(6)
        phi_x = wing_rock_regressor(phi, p)
        assert phi_x == pytest.approx((1.0, phi, p, abs(phi) * p, abs(p) * p, phi ** 3), rel=1e-15)
        assert wing_rock.uncertainty(W, phi, p) == pytest.approx(
            float(np.dot(W, phi_x)), rel=1e-14, abs=1e-14)
        assert np.array_equal(WingRockBasis().features(phi, p), [phi_x])
