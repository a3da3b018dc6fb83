"""Smooth parameter projection (Pomet & Praly 1992; Lavretsky & Wise 2013, ch. 11).

For weights ``theta`` in R^k, a bound ``theta_max > 0`` and a tolerance
``0 < eps <= 1``, the convex function

    f(theta) = ((1 + eps) |theta|^2 - theta_max^2) / (eps theta_max^2)

is ``<= 0`` inside the ball of radius ``theta_max / sqrt(1 + eps)`` and equals
1 on the sphere ``|theta| = theta_max``.  The projection of an update
direction ``y`` is

    Proj(theta, y) = y - f(theta) (grad f grad f^T / |grad f|^2) y   if f > 0 and y^T grad f > 0
                   = y                                               otherwise,

and since ``grad f`` is parallel to ``theta`` the correction removes the
fraction ``f`` of the outward radial component of ``y``.  Along
``theta_dot = Proj(theta, y)`` the ball ``|theta| <= theta_max`` is invariant,
the law is unchanged inside the inner ball, and it is Lipschitz (smooth
in between), which keeps the Lyapunov argument of MRAC intact:
``(theta - theta*)^T (Proj(theta, y) - y) <= 0`` for ``|theta*| <= theta_max / sqrt(1 + eps)``.
"""
from __future__ import annotations

import math

import numpy as np


def projection_function(theta: np.ndarray, theta_max: float, eps: float) -> float:
    """``f(theta)`` of the module docstring."""
    return ((1.0 + eps) * float(theta @ theta) - theta_max ** 2) / (eps * theta_max ** 2)


def project(theta: np.ndarray, y: np.ndarray, theta_max: float, eps: float) -> np.ndarray:
    """``Proj(theta, y)``: the update direction ``y`` with its outward part scaled down near the bound."""
    f = projection_function(theta, theta_max, eps)
    if f <= 0.0:
        return y
    radial = float(theta @ y)
    if radial <= 0.0:
        return y
    return y - f * radial / float(theta @ theta) * theta


def integrate_projected(theta: np.ndarray, y: np.ndarray, h: float, theta_max: float,
                        eps: float) -> np.ndarray:
    """Integrate ``theta_dot = Proj(theta, y)`` over ``h`` seconds with ``y`` held constant.

    Inside the inner ball the flow is the straight line ``theta + h y``, and
    since ``f`` is convex, the line is exact whenever both of its ends are in
    the inner ball.  Otherwise RK4 substeps of length at most
    ``0.1 eps theta_max / |y|`` follow the curved flow; a final radial clamp
    removes the remaining integration error so that ``|theta| <= theta_max``
    holds exactly after every step.  A non-finite ``y`` gives a non-finite
    result, which :meth:`~fmu_controller.controller.AdaptiveController.advance` refuses.
    """
    end = theta + h * y
    inner = theta_max ** 2 / (1.0 + eps)
    if float(theta @ theta) <= inner and float(end @ end) <= inner:
        return end
    speed = float(np.linalg.norm(y))
    if not math.isfinite(speed):  # a non-finite y: ``end`` is not finite and the step is refused
        return end
    n = min(200, max(1, math.ceil(h * speed / (0.1 * eps * theta_max))))
    dt = h / n
    th = theta.copy()
    for _ in range(n):
        k1 = project(th, y, theta_max, eps)
        k2 = project(th + 0.5 * dt * k1, y, theta_max, eps)
        k3 = project(th + 0.5 * dt * k2, y, theta_max, eps)
        k4 = project(th + dt * k3, y, theta_max, eps)
        th = th + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    norm = float(np.linalg.norm(th))
    if norm > theta_max:
        th *= theta_max / norm
    return th
