"""The adaptive controller core: one implementation for the FMU, the in-process loop and the tests.

Control law (the design's sign convention; the paper writes ``k = -Kx``)::

    u_cmd = -Kx x + kr r - u_ad                       [rad/s^2]  (output delta_a_cmd)
    u     = clip(u_cmd, -delta_a_limit, delta_a_limit)  (output delta_a; u_cmd without a limit)
    u_ad  = W^T Phi_1(x)                              (a draw of the features)
    u_ad_mean = W^T mean_i(Phi_i(x)),  u_ad_std = std_i(W^T Phi_i(x))  (sample std, N - 1)
    e     = x - x_m                                   (x_m: the hedged reference model)
    W_dot = Proj_D(Gamma D (mean_i(Phi_i(x)) s - c W)),  s = e^T P B,  B = [0, 1]^T
    D     = diag(g, ..., g, 1)                        (D = I but in the deep modes)

``D`` scales the gain of the learned features by ``g`` and keeps ``Gamma``
for the constant feature, so that swapping in trained features does not
raise the adaptive loop's gain (the deep modes; :mod:`fmu_controller.learner`,
"The adaptation gain at a swap"); ``Proj_D`` is the projection in ``D``'s
metric (:mod:`fmu_controller.projection`).  ``c`` [1/s] is the robust
modification, ``modification``: 0 (``none``, the paper's law), ``Gamma
sigma`` (``sigma``, Ioannou and Kokotovic 1983), ``Gamma mu |s|`` (``e``,
Narendra and Annaswamy 1987),
with ``sigma`` or ``mu`` = ``modification_gain``.  Both pull ``W`` toward 0,
so they bound it without persistent excitation, at the price of a bias in
the estimate: ``W`` settles where ``Phi s = sigma W`` (or ``mu |s| W``),
which needs a standing tracking error.  They can help on a plant far from the
nominal one and cost tracking on the paper's, so they are off by default: the
paper's law, and the tuned comparison, are without them (measured:
docs/design.md, "Robust modification").

The reference model is moved back by the hedge ``nu_h = u_cmd - a(t)``, the
part of the command the actuator does not deliver (:mod:`fmu_controller.hedging`,
which also says when each step's hedge is known and why there is no algebraic
loop).

Sampled-data semantics, one communication step ``[t_k, t_k + h]``:

1. :meth:`evaluate` at ``t_k`` with the measurement ``x_k`` and command
   ``r_k``: features, ``u_k``, ``e_k``.  It is a pure function of the
   controller state and its arguments (the random draws for step ``k`` are
   fixed before the step), so an FMU can evaluate it lazily whenever its
   inputs change and outputs are read (``delta_a`` has direct feedthrough).
2. :meth:`advance` over ``h``: ``W`` follows the projected law with
   ``x_k``, ``e_k`` held (zero-order hold; exact inside the projection's inner
   ball), the reference model is integrated exactly with the step's hedge
   (with ``hedging = measured`` at the next :meth:`evaluate`, when the
   actuator's output at the step's end is known), the learner (deep modes)
   sees the data point with the input the actuator applied, and the draws for
   step ``k + 1`` are made.

The reference model starts at the first measured state (``x_m(t_0) = x(t_0)``),
so the tracking error starts at zero for any initial condition of the plant.

The clock ``time`` [s] starts at the host's start time ``t_0`` (``start_time``)
and advances by ``h`` per step (an FMU sets it to the host's communication
point before each step); the learner's training schedule counts from ``t_0``,
so a run shifted in time trains at the same times after its start.
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from fmu_common.state_schema import Schema, boolean, finite, like, none, record

from . import kernel
from .basis import RBFBasis, WingRockBasis
from .config import PARAMETERS, ConfigError, ControllerConfig
from .hedging import Hedging
from .lyapunov import lyapunov_matrix
from .projection import integrate_projected
from .reference_model import ReferenceModel


class Evaluation:
    """Everything the controller computes at one communication point."""

    __slots__ = ("x", "r", "applied", "phi_mean", "u_ad", "u_ad_mean", "u_ad_std", "e", "delta_a",
                 "x_m", "delta_a_cmd", "hedge", "applied_before")

    def __init__(self, x, r, applied, phi_mean, u_ad, u_ad_mean, u_ad_std, e, delta_a, x_m,
                 delta_a_cmd, hedge, applied_before) -> None:
        self.x = x
        self.r = r
        self.applied = applied  # the actuator's output given to evaluate (hedging = measured)
        self.phi_mean = phi_mean
        self.u_ad = u_ad
        self.u_ad_mean = u_ad_mean
        self.u_ad_std = u_ad_std
        self.e = e
        self.delta_a = delta_a
        self.x_m = x_m
        self.delta_a_cmd = delta_a_cmd
        self.hedge = hedge  # mean hedge over the step that ended here [rad/s^2]
        self.applied_before = applied_before  # measured: mean input applied over that step


def make_basis(config: ControllerConfig):
    """The fixed basis of mode ``mrac``; ``None`` for ``baseline``."""
    if config.mode == "baseline":
        return None
    if config.mode == "mrac":
        if config.basis == "rbf":
            return RBFBasis(config.rbf_grid, config.rbf_phi_max, config.rbf_p_max)
        return WingRockBasis()
    raise ValueError(f"mode {config.mode!r} has no fixed basis")


def build_controller(config: ControllerConfig, start_time: float = 0.0) -> "AdaptiveController":
    """The controller for ``config`` starting at ``start_time`` [s], with the deep learner for
    ``dmrac``/``sdmrac``."""
    learner = None
    if config.deep:
        from .learner import DeepLearner  # only the deep modes need it

        learner = DeepLearner(config)
    return AdaptiveController(config, learner, start_time)


class AdaptiveController:
    """Baseline, MRAC, DMRAC and S-DMRAC on one code path (see the module docstring)."""

    def __init__(self, config: ControllerConfig, learner: Any = None, start_time: float = 0.0) -> None:
        self.config = config
        self.ref = ReferenceModel(config.omega_n, config.zeta)
        self.hedging = Hedging(config)
        self.P = lyapunov_matrix(self.ref.a_m)
        self.PB = self.P[:, 1].copy()
        self.Kx = np.array([config.Kx_phi, config.Kx_p])
        # The law's two-term products in plain floats: the same IEEE operations as numpy's
        # dot of two 2-vectors (no fused multiply-add there), at a fraction of the call cost.
        self._neg_kx = (-float(config.Kx_phi), -float(config.Kx_p))
        self._pb = (float(self.PB[0]), float(self.PB[1]))
        self.learner = learner
        self.basis = learner.features if learner is not None else make_basis(config)
        self._fused_law = learner.features.features_and_law if learner is not None else None
        self.W = np.zeros(self.basis.size) if self.basis is not None else np.zeros(0)
        # The law's step inside the projection's inner ball in C (kernel.LawStep; the numpy
        # lines of advance and integrate_projected are its reference).
        self._law_step = (kernel.LawStep(self.basis.size)
                          if self.basis is not None and kernel.available() else None)
        if learner is not None:
            self.W = learner.initial_weights(self.W)
        self.start_time = self.time = float(start_time)
        if learner is not None:
            learner.origin = self.start_time
        self.started = False
        self._last: Evaluation | None = None
        self._norm_of: np.ndarray | None = None  # the W whose norm _norm is
        self._norm = 0.0

    # ------------------------------------------------------------------ step
    def evaluate(self, phi: float, p: float, r: float, applied: float | None = None) -> Evaluation:
        """Controller outputs at the current time for measurement ``(phi, p)``, command ``r`` and,
        with ``hedging = measured``, the actuator's output ``applied`` [rad/s^2] (ignored
        otherwise; required once the controller has stepped)."""
        last = self._last
        if (last is not None and last.x[0] == phi and last.x[1] == p and last.r == r
                and last.applied == applied):
            return last
        x = np.array([phi, p])
        if self.started:
            now = self.hedging.reference_now(self.ref, self.ref.x_m, applied)
            x_m, hedge, applied_before = now.x_m, now.hedge, now.applied
        else:
            x_m, hedge, applied_before = x, 0.0, None
        law = None if self._fused_law is None else self._fused_law(phi, p, self.W)
        if law is not None:  # the deep modes' kernel: the draws and the lines below in one call
            phi_mean, u_ad, u_ad_mean, u_ad_std = law
        elif self.basis is None:
            phi_mean, u_ad, u_ad_mean, u_ad_std = None, 0.0, 0.0, 0.0
        else:
            draws = self.basis.features(phi, p)
            values = draws @ self.W
            u_ad = float(values[0])
            n = draws.shape[0]
            if n > 1:
                phi_mean = np.add.reduce(draws, axis=0) / n  # draws.sum(axis=0), faster
                u_ad_mean = float(phi_mean @ self.W)  # = mean of the draws' values
                dev = values - u_ad_mean
                u_ad_std = math.sqrt(float(dev @ dev) / (n - 1))
            else:
                phi_mean = draws[0]
                u_ad_mean, u_ad_std = u_ad, 0.0
        e = x - x_m
        nk = self._neg_kx
        delta_a_cmd = nk[0] * phi + nk[1] * p + self.config.kr * r - u_ad
        delta_a = self.hedging.limit(delta_a_cmd)
        self._last = Evaluation(x, r, applied, phi_mean, u_ad, u_ad_mean, u_ad_std, e, delta_a,
                                x_m, delta_a_cmd, hedge, applied_before)
        return self._last

    def advance(self, phi: float, p: float, r: float, h: float,
                applied: float | None = None) -> str | None:
        """Adapt ``W``, step the reference model and the learner over ``[t, t + h]`` (``applied``
        as for :meth:`evaluate`).

        Returns ``None``, or a message if the step would make ``W`` or ``x_m``
        non-finite; the state is then left exactly as it was.

        Without a robust modification, a step whose ends both lie in the projection's inner
        ball is the straight line ``W + h y``: the C kernel computes it, with ``|W|^2`` and the
        MRGeN target, in one call (:class:`fmu_controller.kernel.LawStep`); the numpy lines
        below are its reference, and compute every other step.
        """
        ev = self.evaluate(phi, p, r, applied)
        c = self.config
        W = self.W
        w2 = target = None  # |W|^2 and the MRGeN target, if the kernel computed them
        if self.basis is not None:
            e0, e1 = ev.e.tolist()
            pb = self._pb
            s = e0 * pb[0] + e1 * pb[1]  # e^T P B
            d = None if self.learner is None else self.learner.gain_scale  # D (docstring)
            leak = self._leak(c.Gamma, s)
            inside = None if leak or self._law_step is None else self._law_step(
                W, ev.phi_mean, d, c.Gamma * s, h, c.W_max ** 2 / (1.0 + c.proj_eps))
            if inside is not None:  # the kernel: the unprojected step inside the inner ball
                W, w2, target = inside
            else:
                y = (c.Gamma * s) * (ev.phi_mean if d is None else d * ev.phi_mean)
                W = integrate_projected(W, y, h, c.W_max, c.proj_eps, leak, d)
        try:
            x_m, applied_mean, hedging = self.hedging.step(
                self.ref, ev.x_m, r, ev.delta_a_cmd, ev.delta_a, self.time, h, applied)
        except ValueError as exc:
            return f"the controller's actuator model: {exc}"
        # |W| <= W_max after the projected law, so W @ W is finite exactly when W is.
        x0, x1 = x_m.tolist()
        numpy_norm = w2 is None
        if numpy_norm:
            w2 = float(W @ W) if W.size else 0.0
        if not (math.isfinite(w2) and math.isfinite(x0) and math.isfinite(x1)):
            return (f"the step from t = {self.time:g} s would make the adaptive weights or the "
                    f"reference model non-finite (inputs phi = {phi!r}, p = {p!r}, r = {r!r})")
        self.W, self.ref.x_m, self.started = W, x_m, True
        # W_norm is numpy's W @ W whatever computed the step (the kernel's sum rounds in
        # another order, and a restored state recomputes the norm): this product, or the
        # property's at the first read.
        self._norm_of, self._norm = (W, math.sqrt(w2)) if numpy_norm else (None, 0.0)
        self.hedging.commit(hedging)
        self.time += h
        if self.learner is not None:
            if target is None:
                target = float(ev.phi_mean @ self.W)
            new_w = self.learner.observe(self.time, ev.x, target, self.W, applied_mean, h,
                                         ev.applied_before,
                                         math.hypot(float(ev.e[0]), float(ev.e[1])))
            if new_w is not None:
                self.W = new_w
        if self.basis is not None and self.basis.draws > 1:
            self.basis.resample(h)
        self._last = None
        return None

    def _leak(self, gamma: float, s: float) -> float:
        """The robust modification's ``c`` [1/s] in ``W_dot = Proj(gamma Phi s - c W)`` (with
        ``D``: ``Proj_D(D (gamma Phi s - c W))``), ``s = e^T P B``: ``gamma sigma``
        (sigma-modification), ``gamma mu |s|`` (e-modification), 0."""
        c = self.config
        if c.modification == "sigma":
            return gamma * c.modification_gain
        if c.modification == "e":
            return gamma * c.modification_gain * abs(s)
        return 0.0

    def retune(self, **changes: Any) -> None:
        """Change tunable parameters (``Gamma``) between steps.

        The controller owns the configuration: the new one replaces it here and
        in the learner and its trainer, so none of them keeps a stale copy.
        ``ConfigError`` for a parameter that is not tunable or a value out of range.
        """
        fixed = sorted(set(changes) - _TUNABLE)
        if fixed:
            raise ConfigError(f"{', '.join(fixed)} cannot change during a run (tunable: "
                              f"{', '.join(sorted(_TUNABLE))})")
        self.config = replace(self.config, **changes)
        if self.learner is not None:
            self.learner.set_config(self.config)

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict[str, Any]:
        """Everything that determines the future: weights, reference model, time, learner."""
        return {"W": self.W.copy(), "x_m": self.ref.x_m.copy(), "time": self.time,
                "start_time": self.start_time, "started": self.started,
                "hedging": self.hedging.get_state(),
                "learner": self.learner.get_state() if self.learner is not None else None}

    def state_schema(self) -> Schema:
        """What :meth:`set_state` accepts (:mod:`fmu_common.state_schema`): the fields of
        :meth:`get_state`, with this controller's shapes."""
        return record({"W": like(self.W), "x_m": like(self.ref.x_m), "time": finite,
                       "start_time": finite, "started": boolean,
                       "hedging": self.hedging.state_schema(),
                       "learner": none if self.learner is None else self.learner.state_schema()})

    def set_state(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`get_state` (for a controller built from the same configuration);
        ``ValueError`` naming the field if ``state`` does not fit :meth:`state_schema` (then
        nothing changed)."""
        problem = self.state_schema()(state, "core.controller")
        if problem is not None:
            raise ValueError(problem)
        W = np.asarray(state["W"], dtype=float)
        self.W = W.copy()
        self.ref.x_m = np.asarray(state["x_m"], dtype=float).copy()
        self.time = float(state["time"])
        self.start_time = float(state["start_time"])
        self.started = bool(state["started"])
        self.hedging.set_state(state["hedging"])
        if self.learner is not None:
            self.learner.origin = self.start_time
        if self.learner is not None:
            self.learner.set_state(state["learner"])
        self._last = None

    def mean_estimate(self, states: np.ndarray) -> np.ndarray:
        """``u_ad_mean = W^T mean_i Phi_i(x)`` [rad/s^2] of the current model at each row
        ``x = (phi, p)`` of ``states`` ``(n, 2)``, with the current draws (0 for ``baseline``)."""
        if self.basis is None:
            return np.zeros(len(states))
        return np.array([float(self.basis.features(phi, p).mean(axis=0) @ self.W)
                         for phi, p in states])

    @property
    def W_norm(self) -> float:
        W = self.W
        if self._norm_of is not W:  # the norm of the same array is asked for at every read
            self._norm_of, self._norm = W, math.sqrt(float(W @ W)) if W.size else 0.0
        return self._norm

    def learner_stats(self) -> dict[str, float]:
        """Buffer and training counters (zeros without a learner)."""
        if self.learner is None:
            return _NO_LEARNER
        return self.learner.stats()

    def drain_messages(self) -> list[tuple[str, str]]:
        """``(level, text)`` events since the last call; level is ``"info"``, ``"warning"`` or
        ``"error"`` (something the user asked for failed, e.g. saving the network)."""
        return self.learner.drain_messages() if self.learner is not None else []

    def close(self, save: bool = True) -> None:
        """Stop background work (the asynchronous trainer); save the network if configured and ``save``."""
        if self.learner is not None:
            self.learner.close(save=save)


_TUNABLE = frozenset(v.name for v in PARAMETERS if v.variability == "tunable")
_NO_LEARNER = {"buffer_size": 0, "train_count": 0, "train_rejected": 0, "train_loss": 0.0}
