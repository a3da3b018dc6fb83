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
handed the adaptive law's forgetting on to the new model.  Measured on the
paper run (seed 0, defaults with ``targets = measured``, before the buffer
averaged the samples it does not admit): with ``rho`` = 0.3
/ 0.03 / 0.003 the final model error is 0.057 / 0.064 / 0.020 rad/s^2 for
DMRAC and 0.057 / 0.038 / 0.057 for S-DMRAC, the largest step change of
``u_ad_mean`` about the same (0.029-0.031 DMRAC); ``rho`` stays 0.3, chosen
for the first version as follows.

Choice of the design and of ``rho`` (paper scenario, h = 0.01 s, defaults,
seeds 0..4, in-process loop; the largest step-to-step change of
``u_ad_mean`` at the swap steps, S-DMRAC / DMRAC, in rad/s^2):

- trained head (the previous design): 0.65 / 1.10; keeping the old ``W``
  with the new features: 0.36 / 0.57;
- a first refit with the current state as a row weighted like 10 buffers
  instead of the constraint (seed 0): ``rho = 1e-4 .. 1e-3`` is
  ill-conditioned for DMRAC (``|W'|`` reached 26, beyond ``W_max``; jumps up
  to 2.5); posterior-mean features (noise 0) instead of the step's draws
  changed the S-DMRAC figures by less than 0.003 (seeds 0..4);
- the refit with the constraint, fitting the mean features only:
  ``rho = 0.1`` gives 0.034 / 0.019 (whole run 0.107 / 0.100, ``|W|`` up to
  2.3), ``rho = 0.3`` 0.036 / 0.006 (whole run 0.106 / 0.045), ``rho = 1``
  0.064 / 0.007 (whole run 0.111 / 0.054); so ``rho = 0.3``.  With more
  training it left S-DMRAC jumps at the swaps (seed 1): 0.51 at 1000
  training steps, 1.51 with a 1 s training interval;
- this refit (every draw fitted, ``rho = 0.3``; the same as the previous
  one for DMRAC): 0.033 / 0.006, whole run 0.086-0.108 / 0.031-0.045; seed 1
  at 1000 steps 0.12, at a 1 s interval 0.23, at 300 steps 0.064 and at 2 s
  0.049 (DMRAC at most 0.027 in all of these).  RMS ``e_phi`` is 0.0242 /
  0.0231 rad against 0.0327 / 0.0297 with the trained head.  The remaining
  S-DMRAC change at a swap is mostly the next step's fresh feature draws;
  the whole-run maxima of S-DMRAC (0.108 on seed 3 at t = 82 s, 0.32 at 300
  steps) are not at swaps: they are the Monte-Carlo spread of the 5-draw
  mean, which grows as training widens the posterior.

A blend of the two models over a window only spreads the jump: to bring the
measured 1.1 rad/s^2 under 0.1 it needs a window of at least 0.11 s (longer
for larger jumps: 1.9 at 500 training steps), two networks in the state and
in every step of the window, and it still ends at the trained head's
estimate fitted to stale targets; the refit needs neither (its cost per
swap is in docs/design.md).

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
