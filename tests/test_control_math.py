"""Reference model, Lyapunov matrix and projection, each checked against an independent computation."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fmu_controller.lyapunov import lyapunov_matrix
from fmu_controller.projection import integrate_projected, project, projection_function
from fmu_controller.reference_model import ReferenceModel, discretize, reference_matrices


# ---------------------------------------------------------------- reference model
def test_reference_model_has_unit_dc_gain():
    a_m, b_m = reference_matrices(2.0, 0.5)
    assert np.allclose(a_m, [[0, 1], [-4, -2]]) and np.allclose(b_m, [0, 4])
    steady = -np.linalg.solve(a_m, b_m)  # x_ss = -A_m^-1 B_m r with r = 1
    assert steady == pytest.approx([1.0, 0.0], abs=1e-14)
    ref = ReferenceModel(2.0, 0.5)
    for _ in range(3000):  # 30 s of a unit step: settled (time constant 1 s)
        ref.step(1.0, 0.01)
    assert ref.x_m == pytest.approx([1.0, 0.0], abs=1e-9)


@pytest.mark.parametrize("h", [0.001, 0.01, 0.05, 0.3])
def test_reference_model_step_is_exact(h):
    a_m, b_m = reference_matrices(2.0, 0.5)
    x0, r = np.array([0.3, -0.7]), 0.8
    sol = solve_ivp(lambda t, x: a_m @ x + b_m * r, (0, h), x0, method="DOP853", rtol=1e-13, atol=1e-15)
    ref = ReferenceModel(2.0, 0.5)
    ref.x_m = x0.copy()
    ref.step(r, h)
    assert ref.x_m == pytest.approx(sol.y[:, -1], abs=1e-12)


def test_discretization_composes_over_half_steps():
    a_m, b_m = reference_matrices(3.0, 0.2)
    a1, b1 = discretize(a_m, b_m, 0.1)
    a2, b2 = discretize(a_m, b_m, 0.05)
    assert a1 == pytest.approx(a2 @ a2, abs=1e-14)
    assert b1 == pytest.approx(a2 @ b2 + b2, abs=1e-14)


# ---------------------------------------------------------------- Lyapunov
@pytest.mark.parametrize("wn,zeta", [(2.0, 0.5), (1.0, 0.1), (5.0, 1.5)])
def test_lyapunov_matrix_solves_the_equation(wn, zeta):
    a_m, _ = reference_matrices(wn, zeta)
    P = lyapunov_matrix(a_m)
    assert a_m.T @ P + P @ a_m == pytest.approx(-np.eye(2), abs=1e-12)
    assert np.allclose(P, P.T) and np.all(np.linalg.eigvalsh(P) > 0)
    # independent solution: vec(A^T P + P A) = (I kron A^T + A^T kron I) vec(P)
    n = 2
    K = np.kron(np.eye(n), a_m.T) + np.kron(a_m.T, np.eye(n))
    P2 = np.linalg.solve(K, -np.eye(n).ravel(order="F")).reshape(n, n, order="F")
    assert P == pytest.approx(P2, abs=1e-12)


def test_lyapunov_rejects_unstable_reference_model():
    with pytest.raises(ValueError, match="Hurwitz"):
        lyapunov_matrix(np.array([[0.0, 1.0], [1.0, 0.0]]))


def test_paper_lyapunov_matrix_closed_form():
    # For A_m = [[0,1],[-4,-2]], Q = I: P = [[1.5, 0.125], [0.125, 0.3125]].
    P = lyapunov_matrix(reference_matrices(2.0, 0.5)[0])
    assert P == pytest.approx(np.array([[1.5, 0.125], [0.125, 0.3125]]), abs=1e-14)


# ---------------------------------------------------------------- projection
W_MAX, EPS = 2.0, 0.1


def test_projection_is_inactive_inside_the_inner_ball():
    rng = np.random.default_rng(0)
    for _ in range(200):
        theta = rng.standard_normal(6)
        theta *= rng.uniform(0, W_MAX / np.sqrt(1 + EPS)) / np.linalg.norm(theta)
        y = rng.standard_normal(6) * 10
        assert np.array_equal(project(theta, y, W_MAX, EPS), y)
        small = 1e-3 * y / np.linalg.norm(y) * (W_MAX / np.sqrt(1 + EPS) - np.linalg.norm(theta))
        assert np.array_equal(integrate_projected(theta, small, 1.0, W_MAX, EPS), theta + small)


@pytest.mark.slow
def test_projection_keeps_the_bound_under_adversarial_updates():
    rng = np.random.default_rng(1)
    theta = np.zeros(10)
    worst = 0.0
    for k in range(1000):
        # adversary: mostly outward, huge, random magnitude and direction
        outward = theta / (np.linalg.norm(theta) + 1e-12)
        y = rng.uniform(0, 1e4) * (outward + 0.5 * rng.standard_normal(10))
        theta = integrate_projected(theta, y, rng.uniform(1e-4, 0.1), W_MAX, EPS)
        worst = max(worst, float(np.linalg.norm(theta)))
    assert worst <= W_MAX * (1 + 1e-12)
    assert worst > 0.99 * W_MAX  # the adversary did push to the bound


def test_projection_removes_the_outward_component_on_the_boundary():
    theta = np.array([W_MAX, 0.0])
    assert projection_function(theta, W_MAX, EPS) == pytest.approx(1.0)
    out = project(theta, np.array([5.0, 3.0]), W_MAX, EPS)
    assert out == pytest.approx([0.0, 3.0], abs=1e-12)  # tangential part kept
    inward = project(theta, np.array([-5.0, 3.0]), W_MAX, EPS)
    assert inward == pytest.approx([-5.0, 3.0])  # inward updates untouched


def test_projection_does_not_increase_the_weight_error():
    """(theta - theta*)^T (Proj(theta, y) - y) <= 0 for theta* in the inner ball: MRAC stability holds."""
    rng = np.random.default_rng(2)
    for _ in range(2000):
        theta = rng.standard_normal(4)
        theta *= rng.uniform(0.9, 1.0) * W_MAX / np.linalg.norm(theta)
        star = rng.standard_normal(4)
        star *= rng.uniform(0, 1) * W_MAX / np.sqrt(1 + EPS) / np.linalg.norm(star)
        y = rng.standard_normal(4)
        assert (theta - star) @ (project(theta, y, W_MAX, EPS) - y) <= 1e-12


def test_projected_flow_matches_scipy():
    theta0, y = np.array([1.8, 0.5, -0.2]), np.array([3.0, -1.0, 2.0])
    sol = solve_ivp(lambda t, th: project(th, y, W_MAX, EPS), (0, 0.2), theta0, method="DOP853",
                    rtol=1e-12, atol=1e-12)
    assert integrate_projected(theta0, y, 0.2, W_MAX, EPS) == pytest.approx(sol.y[:, -1], abs=1e-6)


def test_the_weighted_projection_keeps_the_ball_and_the_weighted_lyapunov_inequality():
    """Proj_D (a diagonal gain D): theta^T Proj_D = (1 - f) theta^T y on the outward side, so the
    ball is invariant, and (theta - theta*)^T D^-1 (Proj_D(theta, y) - y) <= 0."""
    rng = np.random.default_rng(5)
    for _ in range(2000):
        d = rng.uniform(0.05, 1.0, 4)
        theta = rng.standard_normal(4)
        theta *= rng.uniform(0.9, 1.0) * W_MAX / np.linalg.norm(theta)
        star = rng.standard_normal(4)
        star *= rng.uniform(0, 1) * W_MAX / np.sqrt(1 + EPS) / np.linalg.norm(star)
        y = d * rng.standard_normal(4)
        out = project(theta, y, W_MAX, EPS, d)
        f = projection_function(theta, W_MAX, EPS)
        if f > 0 and theta @ y > 0:
            assert theta @ out == pytest.approx((1 - f) * (theta @ y), rel=1e-9, abs=1e-12)
        assert (theta - star) @ ((out - y) / d) <= 1e-12
    assert np.array_equal(project(theta, y, W_MAX, EPS, np.ones(4)), project(theta, y, W_MAX, EPS))


def test_the_weighted_projected_flow_matches_scipy():
    theta0, d = np.array([1.8, 0.5, -0.2]), np.array([0.2, 0.2, 1.0])
    y = d * np.array([30.0, -10.0, 20.0])
    for c in (0.0, 3.0):
        sol = solve_ivp(lambda t, th: project(th, y - c * d * th, W_MAX, EPS, d), (0, 0.2), theta0,
                        method="DOP853", rtol=1e-12, atol=1e-12)
        got = integrate_projected(theta0, y, 0.2, W_MAX, EPS, c, d)
        assert got == pytest.approx(sol.y[:, -1], abs=1e-6)
        assert np.linalg.norm(got) <= W_MAX
    # inside the inner ball: each component relaxes at its own rate c d_i (closed form)
    W0, c, h = np.array([0.3, -0.2, 0.1]), 4.0, 0.05
    want = W0 + (1 - np.exp(-c * d * h)) * (y / (c * d) - W0)
    assert integrate_projected(W0, y, h, 20.0, EPS, c, d) == pytest.approx(want, abs=1e-15)
