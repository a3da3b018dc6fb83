"""Refit of the output weights when trained features are swapped in: the model keeps its data, the estimate does not jump.

A training round changes the feature network ``Phi_old -> Phi_new``.  The
new weights ``W' = W + d`` make every draw of the new model fit the stored
targets ``y_j`` on the buffer points ``x_1 .. x_M`` (the memory of the
whole visited region), while the new mean estimate equals the current one
exactly at the current state ``x_now`` (the point the controller just
evaluated)::

    minimise    (1/(M N)) sum_j sum_i (Phi_new,i(x_j)^T W' - y_j)^2 + rho |d|^2
    subject to  Phibar_new(x_now)^T W' = Phibar_old(x_now)^T W

``Phi_i`` are the ``N`` draws the controller used in the step that ends at
the swap (``[h(x), 1]``, one deterministic draw for ``dmrac``) and
``Phibar`` their mean, the feature of the MRAC law, so the constraint keeps
the ``u_ad_mean`` just output to rounding.  Per point the data term is the
squared error of the new mean estimate plus the spread of the new draws,
``(Phibar_new^T W' - y_j)^2 + W'^T C_j W'`` (``C_j`` the draws' covariance):
it also keeps ``W'`` out of the directions in which the new draws scatter,
so the Monte-Carlo noise of ``u_ad_mean`` and of the drawn ``u_ad`` does not
grow at the swap.  With the rows ``F`` (all ``M N`` draws), their targets
``b`` and ``a = Phibar_new(x_now)``, ``s = (Phibar_old(x_now) - a)^T W``,
the closed-form solution is (``G`` is symmetric positive definite)::

    G   = F^T F / (M N) + rho I,    d_0 = G^-1 F^T (b - F W) / (M N)
    d   = d_0 + G^-1 a (s - a^T d_0) / (a^T G^-1 a)

``rho`` [1] pulls ``W'`` towards ``W`` in the directions the data do not
determine (the smallest change of the adaptive weights that fits the data
and keeps the estimate); ``Phi`` is dimensionless, ``W`` and ``u_ad`` are in
rad/s^2.

Fitting the stored targets rather than the current estimate on the buffer
(the first version of this refit) is what lets training improve the model
over the visited region: with the current estimate as the target every swap
handed the adaptive law's forgetting on to the new model.  The constraint
replaced a heavily weighted row at ``x_now``, which was ill-conditioned for
small ``rho``; ``rho = 0.3`` was chosen by the step change of
``u_ad_mean`` at the swaps against the trained head as the new ``W`` (the
previous design, up to 1.1 rad/s^2 at a swap) and against other ``rho``.  A
blend of the old and new models over a window would only spread the jump,
at the cost of two networks in the state (measured, with the refit's cost
per swap: docs/design.md, "Swapping in a trained network").

The caller keeps ``W'`` inside the projection ball ``|W| <= W_max``
(scaling it onto the sphere if needed) so the Lyapunov argument of the
projected law holds from the swap on; the training interval is the dwell
time between switches.
"""
from __future__ import annotations

import numpy as np

from .network import NumpyFeatures

#: ``rho`` of the module docstring: the pull of ``W'`` towards ``W`` (chosen by measurement).
REFIT_RIDGE = 0.3


def feature_draws(net: NumpyFeatures, x: np.ndarray, noises: list[np.ndarray]) -> np.ndarray:
    """``[h_i(x_j), 1]`` for the noise rows ``noises[l]`` ``(N, n_l)`` at every row of ``x``
    ``(M, 2)``: ``(M, N, k + 1)``, in float64.  Without noise layers (``dmrac``) ``N = 1``,
    deterministic.  All ``M N`` rows go through the network at once, so in float32 they
    round differently from the controller's evaluation of one state (by about 1e-7), which
    matters for the constraint at the current state only: :func:`refit_head` evaluates that
    state as the controller does."""
    m = x.shape[0]
    if noises:
        n = noises[0].shape[0]
        h = net(np.repeat(x, n, axis=0), [np.tile(e, (m, 1)) for e in noises])
        h = h.reshape(m, n, h.shape[-1])
    else:
        h = net(x, [])[:, None, :]
    return np.concatenate([h, np.ones(h.shape[:2] + (1,))], axis=2)


def refit_weights(targets: np.ndarray, new_draws: np.ndarray, old_now: np.ndarray,
                  new_now: np.ndarray, W: np.ndarray, rho: float = REFIT_RIDGE) -> np.ndarray:
    """``W'`` of the module docstring from the targets ``y_j`` ``(M,)``, the new draws
    ``Phi_new,i(x_j)`` ``(M, N, n)`` (``M`` may be 0), ``Phibar_old(x_now)`` and
    ``Phibar_new(x_now)`` ``(n,)``."""
    n = W.size
    F = new_draws.reshape(-1, n)
    b = np.repeat(targets, new_draws.shape[1])
    G = rho * np.eye(n)
    g = np.zeros(n)
    if F.shape[0]:
        G += F.T @ F / F.shape[0]
        g = F.T @ (b - F @ W) / F.shape[0]
    d0 = np.linalg.solve(G, g)
    Ga = np.linalg.solve(G, new_now)
    s = float((old_now - new_now) @ W)
    return W + d0 + Ga * ((s - float(new_now @ d0)) / float(new_now @ Ga))


def refit_head(old: NumpyFeatures, new: NumpyFeatures, noises: list[np.ndarray],
               x_data: np.ndarray, y_data: np.ndarray, x_now: np.ndarray,
               W: np.ndarray) -> np.ndarray:
    """``W'`` for the features ``new`` that fits the targets ``y_data`` ``(M,)`` at the buffer
    points ``x_data`` ``(M, 2)`` and keeps ``W^T Phibar_old`` at the current state ``x_now``
    ``(2,)`` (module docstring)."""
    x_now = np.reshape(np.asarray(x_now, dtype=float), (1, 2))
    old_now = old.basis_draws(x_now, noises).mean(axis=0)  # what the controller evaluates
    new_now = new.basis_draws(x_now, noises).mean(axis=0)
    return refit_weights(y_data, feature_draws(new, x_data, noises), old_now, new_now, W)


def mean_square_norm(net: NumpyFeatures, noises: list[np.ndarray], x: np.ndarray) -> float:
    """``mean_j |Phibar(x_j)|^2`` over the rows of ``x`` ``(M, 2)``: the mean squared norm of the
    mean feature vector (bias included, so at least 1) where the data are."""
    phibar = feature_draws(net, x, noises).mean(axis=1)
    return float(np.mean(np.sum(phibar * phibar, axis=1)))


def gain_ratio(old: NumpyFeatures, new: NumpyFeatures, noises: list[np.ndarray],
               x_data: np.ndarray, x_now: np.ndarray) -> float:
    """``n_old / n_new``, the factor by which the adaptation gain is scaled when ``new`` replaces
    ``old``, with ``n = mean |Phibar|^2`` over the buffer points and the current state (see
    :mod:`fmu_controller.learner`, "The adaptation gain at a swap")."""
    x = np.vstack([x_data, np.reshape(x_now, (1, 2))])
    return mean_square_norm(old, noises, x) / mean_square_norm(new, noises, x)
