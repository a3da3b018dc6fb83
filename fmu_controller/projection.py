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

With a diagonal gain ``D = diag(d)``, ``d_i > 0`` (the deep modes' law
``theta_dot = Proj(Gamma D Phi s)``, :mod:`fmu_controller.controller`), the
projection is taken in the metric of ``D`` (Lavretsky & Wise 2013, the
``Gamma``-projection), for ``y = D y'``::

    Proj_D(theta, y) = y - f(theta) (theta^T y) / (theta^T D theta) D theta   if f > 0 and theta^T y > 0

It removes the same fraction ``f`` of the outward rate ``theta^T y`` (so the
ball stays invariant), and the Lyapunov inequality holds in the weighted
form ``(theta - theta*)^T D^-1 (Proj_D(theta, y) - y) <= 0`` that the
Lyapunov function ``W~^T (Gamma D)^-1 W~`` needs.  ``d = None`` is ``D = I``.
"""
from __future__ import annotations

import math

import numpy as np


def projection_function(theta: np.ndarray, theta_max: float, eps: float) -> float:
    """``f(theta)`` of the module docstring."""
    return ((1.0 + eps) * float(theta @ theta) - theta_max ** 2) / (eps * theta_max ** 2)


def project(theta: np.ndarray, y: np.ndarray, theta_max: float, eps: float,
            d: np.ndarray | None = None) -> np.ndarray:
    """``Proj(theta, y)``: the update direction ``y`` with its outward part scaled down near the
    bound; with ``d``, ``Proj_D`` of the module docstring."""
    f = projection_function(theta, theta_max, eps)
    if f <= 0.0:
        return y
    radial = float(theta @ y)
    if radial <= 0.0:
        return y
    if d is None:
        return y - f * radial / float(theta @ theta) * theta
    d_theta = d * theta
    return y - f * radial / float(theta @ d_theta) * d_theta


def integrate_projected(theta: np.ndarray, y: np.ndarray, h: float, theta_max: float,
                        eps: float, leak: float = 0.0, d: np.ndarray | None = None) -> np.ndarray:
    """Integrate ``theta_dot = Proj(theta, y - leak theta)`` over ``h`` seconds with ``y`` and
    ``leak`` [1/s] held constant (``leak > 0``: the sigma- or e-modification of the law); with
    the diagonal gain ``d`` (``y`` already scaled by it), ``theta_dot = Proj_D(theta, y - leak
    D theta)`` (module docstring).

    Inside the inner ball the flow is the straight line ``theta + h y``
    (with a leak, ``theta + (1 - e^{-leak h}) (y / leak - theta)``, which also
    runs along a straight segment, toward ``y / leak``; with ``d`` each component
    relaxes at its own rate ``leak d_i``), and since ``f`` is
    convex, it is exact whenever both of its ends are in the inner ball.
    Otherwise RK4 substeps of length at most ``0.1 eps theta_max / |y|``
    (and ``0.1 / leak``) follow the curved flow; a final radial clamp removes
    the remaining integration error so that ``|theta| <= theta_max`` holds
    exactly after every step.  A non-finite ``y`` gives a non-finite result,
    which :meth:`~fmu_controller.controller.AdaptiveController.advance` refuses.
    """
    if leak and d is not None:
        rate = leak * d
        end = theta + (-np.expm1(-rate * h)) * (y / rate - theta)
    elif leak:
        end = theta + (-math.expm1(-leak * h)) * (y / leak - theta)
    else:
        end = theta + h * y
    inner = theta_max ** 2 / (1.0 + eps)
    if float(theta @ theta) <= inner and float(end @ end) <= inner:
        return end
    d_max = 1.0 if d is None else float(d.max())
    speed = float(np.linalg.norm(y)) + leak * theta_max * d_max
    if not math.isfinite(speed):  # a non-finite y: ``end`` is not finite and the step is refused
        return end
    fastest = leak * d_max  # the largest relaxation rate of the leak [1/s]
    n = min(200, max(1, math.ceil(h * speed / (0.1 * eps * theta_max)), math.ceil(h * fastest / 0.1)))
    dt = h / n
    th = theta.copy()

    def rate(w: np.ndarray) -> np.ndarray:
        if not leak:
            return project(w, y, theta_max, eps, d)
        return project(w, y - leak * (w if d is None else d * w), theta_max, eps, d)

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
