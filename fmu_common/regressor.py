"""The wing-rock regressor, shared by the plant model's tests and the controller's oracle basis.

    Phi(x) = [1, phi, p, |phi| p, |p| p, phi^3]      (phi [rad], p [rad/s])

so that the wing-rock uncertainty is ``Delta(x) = W . Phi(x)`` [rad/s^2]
(:func:`fmu_plant.wing_rock.uncertainty`).  It lives in ``fmu_common``
because the controller FMU bundles ``fmu_common`` and ``fmu_controller``
only, not the plant's package.
"""
from __future__ import annotations


def wing_rock_regressor(phi: float, p: float) -> tuple[float, float, float, float, float, float]:
    """``[1, phi, p, |phi| p, |p| p, phi^3]`` at ``(phi, p)``."""
    return (1.0, phi, p, abs(phi) * p, abs(p) * p, phi ** 3)
