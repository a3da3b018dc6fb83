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
                        eps: float, leak: float = 0.0) -> np.ndarray:
    """Integrate ``theta_dot = Proj(theta, y - leak theta)`` over ``h`` seconds with ``y`` and
    ``leak`` [1/s] held constant (``leak > 0``: the sigma- or e-modification of the law).

    Inside the inner ball the flow is the straight line ``theta + h y``
    (with a leak, ``theta + (1 - e^{-leak h}) (y / leak - theta)``, which also
    runs along a straight segment, toward ``y / leak``), and since ``f`` is
    convex, it is exact whenever both of its ends are in the inner ball.
    Otherwise RK4 substeps of length at most ``0.1 eps theta_max / |y|``
    (and ``0.1 / leak``) follow the curved flow; a final radial clamp removes
    the remaining integration error so that ``|theta| <= theta_max`` holds
    exactly after every step.  A non-finite ``y`` gives a non-finite result,
    which :meth:`~fmu_controller.controller.AdaptiveController.advance` refuses.
    """
    if leak:
        end = theta + (-math.expm1(-leak * h)) * (y / leak - theta)
    else:
        end = theta + h * y
    inner = theta_max ** 2 / (1.0 + eps)
    if float(theta @ theta) <= inner and float(end @ end) <= inner:
        return end
    speed = float(np.linalg.norm(y)) + leak * theta_max
    if not math.isfinite(speed):  # a non-finite y: ``end`` is not finite and the step is refused
        return end
    n = min(200, max(1, math.ceil(h * speed / (0.1 * eps * theta_max)), math.ceil(h * leak / 0.1)))
    dt = h / n
    th = theta.copy()

    def rate(w: np.ndarray) -> np.ndarray:
        return project(w, y - leak * w if leak else y, theta_max, eps)

    for _ in range(n):
        k1 = rate(th)
        k2 = rate(th + 0.5 * dt * k1)
        k3 = rate(th + 0.5 * dt * k2)
        k4 = rate(th + dt * k3)
        th = th + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    norm = float(np.linalg.norm(th))
    if norm > theta_max:
        th *= theta_max / norm
    return th
