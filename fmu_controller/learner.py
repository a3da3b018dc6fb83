"""The deep learner of DMRAC / S-DMRAC: features for the MRAC law, data buffer, training.

The controller (:mod:`fmu_controller.controller`) adapts the output-layer
weights ``W`` (``k + 1`` entries, the last for the constant feature) every
step; this module supplies the features and learns them between steps:

- :class:`DeepFeatures` is the controller's basis.  For ``sdmrac`` it returns
  ``N = mc_samples`` draws ``Phi_i(x)`` of the stochastic features, computed in
  one batched pass: the input row is broadcast against ``N`` rows of
  local-reparameterisation noise per layer, noise that is fixed between two
  :meth:`~DeepFeatures.resample` calls (so repeated evaluations within a step
  agree) and redrawn after every step, in antithetic pairs.  The controller uses the mean of the
  draws in ``W_dot`` and draw 1 in ``u_ad``.  For ``dmrac`` the features are
  deterministic (one draw).

  In time, the noise of consecutive steps is an Ornstein-Uhlenbeck process
  with the correlation time ``draw_correlation_time`` (0.05 s): every
  step's draw is still a standard normal, so a posterior draw, but it moves
  by ``sqrt(2 (1 - exp(-h / tau)))`` of its spread per step (0.60 at ``h =
  0.01 s``) instead of ``sqrt(2)``.  The paper draws "for every x(t)",
  which in continuous time cannot mean white noise; fresh draws at every
  communication point (``draw_correlation_time = 0``) put white noise at the
  host's step rate into the command, so the dither the actuator saw changed
  with the host's step size (measured: docs/design.md, "Draw correlation in
  time").
- :meth:`DeepLearner.observe` offers a data point ``(x, y)`` to the kernel
  buffer every step, and every ``train_interval`` seconds of simulated time
  runs a training round (:mod:`fmu_controller.training_schedule`).

Training targets (``targets``; the paper fixes the MRAC law, not when and from
what the targets are made):

- ``measured`` (default): ``y`` is ``Delta`` estimated from the measurements,
  the time average over the last ``target_window`` seconds of
  ``p_dot - a``, ``a`` the applied input (see :meth:`DeepLearner._measured_point`), at
  the mean state of the window.  A window of 0.1 s keeps sensor noise of std
  ``s`` on ``p`` down to ``s sqrt(2) / 0.1 s`` in a target, and the buffer
  averages every sample its nearest point explains into that point
  (``merge = "mean"`` of :mod:`fmu_controller.buffer`), which averages it
  down further;
- ``mrgen``: the paper's MRGeN target ``y_k = W^T mean_i Phi_i(x_k)`` (the
  network's own estimate of ``Delta``, Joshi et al. 2019), stored at admission.

Why ``measured``: a MRGeN target is as wrong as ``W`` was when it was stored
(the first ones while ``W`` is near 0), so training on it cannot beat the
estimate it learns from; measured targets let the trained model's error fall
well below the untrained one's at the same tracking (measured: docs/design.md,
"Data and training targets" and "Training").  The input in the targets is the
one the actuator applied, as the hedging knows it (:mod:`fmu_controller.hedging`):
the actuator model's mean over each step with ``hedging = model``, the
measured path with ``measured``; with ``off`` it is the command ``delta_a``,
so actuator limits or delays bias the targets (``mrgen`` does not see the
actuator, and does not learn such a bias into the features).

Swapping in a trained network (:mod:`fmu_controller.head_refit`): the round
starts with the head set to the current ``W`` and fits head and inner layers
to the stored targets.  The new inner layers become the features, and the
new ``W`` is a ridge least-squares refit of the output weights to the stored
targets, constrained so that the mean estimate at the current state does not
change: the model remembers the buffer's data, and ``u_ad_mean`` does not
jump (as it did with the trained head itself as the new ``W``).  ``W_new`` is
then scaled into the projection ball ``|W| <= W_max`` if needed, because the
MRAC law's projection (and its Lyapunov argument) assumes ``W`` starts inside
it; the training interval is the dwell time between two switches of the
basis.  The refit is a function of the learner's state (buffer, noise of the
step, ``W``), so a restored state swaps identically.  A refit that is not
finite (a non-finite state) rejects the round.

The adaptation gain at a swap.  The law the controller integrates is
``W_dot = Proj_D(Gamma D Phibar e^T P B)`` with ``D = diag(g, ..., g, 1)``:
the learned features adapt at ``Gamma g``, the constant feature at
``Gamma``.  ``g`` is 1 until the first swap and is then scaled at each swap
by ``n_old / n_new``, the ratio of the mean squared norm ``n = mean_j
|Phibar(x_j)|^2`` of the old and new features over the buffer points and the
current state (:func:`~fmu_controller.head_refit.gain_ratio`).  For features
held fixed the loop the adaptation closes is ``z_dot = Gamma Phibar^T D
Phibar e^T P B`` with ``z = Phibar^T W~``, of gain ``Gamma (g |h|^2 + 1)``
(``Phibar = [h, 1]``).  Training grows the learned features' norm by an
amount that depends on the plant and the seed, and without ``g`` the
effective gain with it, until the sampled adaptive loop can go unstable
(measured: docs/design.md, "The adaptation gain at a swap").  With ``g``
(the product of the ratios, about ``n_0 / n``) the learned features' part
``Gamma g |h|^2`` stays below ``Gamma n_0``, the whole loop gain before the
first swap, and the loop gain below ``Gamma (n_0 + 1)``, over the data of
each swap: ``Gamma`` means the same before and after a swap, and a
``Gamma`` tuned on one plant carries over to another.  The constant
feature is the same function before and after every swap, so its gain is
not scaled: scaling it as well (the first version of this rule) slowed the
adaptation of the estimate's offset by ``g``, down to 0.07-0.13 with more
or more frequent rounds, and made more training worse (measured:
docs/design.md).  Between swaps ``D`` is constant, so the Lyapunov argument
is that of a constant gain matrix, and a swap is a switch like any other.

When a round starts: it falls due at the first communication point ``t >= t_0 + n
train_interval`` (``t_0`` the run's start time :attr:`DeepLearner.origin`) and starts there
if the tracking error ``|e| = |x - x_m|`` (the norm of ``(phi - phi_m, p - p_m)``) is at
most ``swap_error_ratio`` (0.5) times its RMS over the last ``train_interval``
(:meth:`DeepLearner._settled`); otherwise at the first later point where it is, and at the
latest one ``train_interval`` after it fell due, whatever the error.  With ``async`` it
also waits for the round in flight to be swapped in (a round that started late is swapped
in late, after the next one fell due); one still in flight a ``train_interval`` after the
next fell due makes that one skipped, as below.  Why: a swap is a
switch of the adaptive system, and the error of a switched system needs time between
switches to decay.  With a round every second, four swaps landed in each command step's
transient and doubled its tracking error (RMS ``e_phi`` over the run +12 % for both deep
modes against a round every 5 s); waiting until the error has fallen to half its recent
RMS brings that to +5 % (``sdmrac``) and -2 % (``dmrac``).  At the default interval the
paper run tracks as before (RMS ``e_phi`` 0.0233 / 0.0232 rad); ``dmrac``'s rounds start
when due, ``sdmrac``'s when due or up to 0.3 s later, where its settled error, which the
feature draws keep noisy, first dips below half its RMS (measured: docs/design.md, "Swaps
during transients").  The threshold is relative, so a plant whose error is larger all the time
is not kept from training: an absolute one (``|e| <= 0.02``) deferred two of the 20 rounds
on the non-wing-rock plant and cost it 11-13 % RMS.  The decision depends on the state
only, so it is as deterministic as the rest.

When a round is swapped in: ``sync`` at the step that starts it.
``async`` at the first communication point ``t' >= t + train_lag`` (and ``t' > t``) in
*simulated* time; if the worker has not answered by then, the step computes the round
itself (the same numbers, see :mod:`fmu_controller.training_schedule`): so the
controller's behaviour does not depend on the host's speed or load (a seed gives the same
numbers on every host), no round is lost, and a swap-in never costs more than the ``sync``
trainer's round.  A round that falls due while
another is in flight (``train_lag > train_interval``) is skipped, which also
depends on simulated time only.  The adaptation made while an ``async`` round
was in flight is kept: the refit at ``t'`` maps the current ``W(t')`` onto the
new features.  There is no free-running variant (swap in whenever the worker
is done): its results would depend on the host's speed; a real-time host gets
the same never-waiting behaviour from a ``train_lag`` above a round's wall
time (measured: docs/design.md, "Asynchronous training").

Randomness comes only from ``config.seed``: the numpy ``Generator`` of
:func:`~fmu_controller.training_round.training_rng` ``(seed, 0)`` initialises the
network, round ``n`` uses ``(seed, n)``, and one seeded from
``(seed, NOISE_STREAM)`` draws the per-step feature noise.  The normals of the
feature and training noise are made from the raw words of these generators by
Box-Muller (:mod:`fmu_controller.normals`), in the order of the calls, so the
generators' states (saved with the learner's state) fix what follows.  Nothing
touches the global RNGs.
"""
from __future__ import annotations

import copy
import math
import os
from typing import Any

import numpy as np

from fmu_common.state_schema import (Schema, array, boolean, equal, finite, integer, items, like,
                                     list_of, optional, real, record)

from . import kernel
from .blas_threads import one_blas_thread
from .buffer import KernelBuffer
from .config import ControllerConfig
from .head_refit import gain_ratio, refit_head
from .network import Architecture, FeatureNetwork, NumpyFeatures
from .normals import StandardNormals
from .training_schedule import RoundResult, Trainer
from .training_round import Adam, training_rng
from .weights_file import WeightsFileError, load_network, require_torch, save_network

#: Key of the numpy stream of per-step feature noise (the trainer uses other keys).
NOISE_STREAM = 0x6E6F697365
#: How long :meth:`DeepLearner.close` waits for a background round to stop [s].
CLOSE_TIMEOUT = 5.0
#: How long :meth:`DeepLearner.get_state` waits for a background round to finish [s].
STATE_TIMEOUT = 120.0
#: Relative tolerance on the simulated time when a training round falls due.
_TIME_TOL = 1e-9
STATE_VERSION = 7


def check_save_target(path: str) -> None:
    """:class:`WeightsFileError` unless ``save_weights_file = path`` can be written at the end:
    torch importable and the folder existing (checked at initialisation, not after the run)."""
    require_torch("save_weights_file", path)
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise WeightsFileError(f"save_weights_file = {path!r}: the folder {folder!r} does not exist")


class DeepFeatures:
    """Basis of the deep modes: ``features(phi, p)`` is ``(draws, k + 1)``, last column 1."""

    def __init__(self, net: NumpyFeatures, size: int, noise_widths: tuple[int, ...], draws: int,
                 rng: np.random.Generator, tau: float = 0.0) -> None:
        self.size = size
        self.draws = draws
        self.tau = tau
        self._net = net
        self._rng = rng
        # Row i holds draw i's noise of every layer, so the rows drawn (the first half, and
        # the last of an odd N) and the negated ones are contiguous blocks.
        self._noise = np.empty((draws, sum(noise_widths)), dtype=net.dtype)
        self.noises: list[np.ndarray] = []  # views into _noise, (draws, n_l) per layer
        offset = 0
        for width in noise_widths:
            self.noises.append(self._noise[:, offset:offset + width])
            offset += width
        self._x = np.empty((1, 2))
        # The fresh normals of a step: the first half of the draws, and the last of an odd N.
        self._fresh_rows = np.empty((draws // 2 + draws % 2, self._noise.shape[1]), net.dtype)
        self._normals = StandardNormals(rng)
        # The compiled step (kernel.NoiseStep: the normals and their transform in one call);
        # the numpy code of resample and _fresh is its reference.
        self._noise_step = None
        if self.noises and net.dtype == np.float32 and self._normals.compiled:
            self._noise_step = kernel.NoiseStep(self._normals, self._noise, self._fresh_rows)
        self.resample()

    @property
    def network(self) -> NumpyFeatures:
        return self._net

    @property
    def uses_blas(self) -> bool:
        """Whether :meth:`features` runs numpy's products (the reference path), not the kernel."""
        return self._net.kernel is None

    def set_network(self, net: NumpyFeatures) -> None:
        self._net = net

    def features(self, phi: float, p: float) -> np.ndarray:
        """``[Phi_i(x), 1]`` for the current noise, in float64; a pure function of it and
        ``(phi, p)``."""
        if self._net.kernel is not None:
            return self._net.kernel.basis_draws(phi, p, self.noises)
        x = self._x
        x[0, 0], x[0, 1] = phi, p
        return self._net.basis_draws(x, self.noises)

    def features_and_law(self, phi: float, p: float,
                         W: np.ndarray) -> tuple[np.ndarray, float, float, float] | None:
        """``(phi_mean, u_ad, u_ad_mean, u_ad_std)`` of the law for the weights ``W``, by the
        kernel in one call (:meth:`fmu_controller.kernel.FeatureKernel.draws_and_law`);
        ``None`` on the numpy path, where the controller computes them from :meth:`features`."""
        kernel_ = self._net.kernel
        return None if kernel_ is None else kernel_.draws_and_law(phi, p, self.noises, W)

    def resample(self, h: float = 0.0) -> None:
        """Draw the noise of the next step, ``h`` [s] after this one (see :meth:`_fresh`); with a
        correlation time ``tau > 0`` the noise is an Ornstein-Uhlenbeck process,
        ``eps' = rho eps + sqrt(1 - rho^2) xi``, ``rho = exp(-h / tau)``, ``xi`` fresh draws:
        each step's draw is still a standard normal (a posterior draw), but it moves by
        ``sqrt(2 (1 - rho))`` of its spread per step instead of ``sqrt(2)``."""
        correlated = bool(self.tau and h)
        if self._noise_step is not None:  # the normals and the transform in one call
            rho = math.exp(-h / self.tau) if correlated else 0.0
            self._noise_step(correlated, math.sqrt(1.0 - rho * rho), rho)
            return
        if not correlated:
            self._fresh()
            return
        rho = math.exp(-h / self.tau)
        old = self._noise.copy()
        self._fresh()
        self._noise *= math.sqrt(1.0 - rho * rho)
        self._noise += rho * old

    def _fresh(self) -> None:
        """Draw the noise of the next step: ``eps ~ N(0, I)`` in antithetic pairs.

        Draw ``N/2 + i`` uses ``-eps`` of draw ``i`` (an odd ``N`` keeps its last draw
        independent), so only ``ceil(N/2)`` rows are drawn, in one call of
        :class:`~fmu_controller.normals.StandardNormals` (row after row).  Every draw is still a draw of
        the posterior (``-eps`` has the distribution of ``eps``), so ``u_ad`` (draw 1) and
        the mean are unchanged in expectation, but the odd part of the features' response to
        the noise cancels in the mean, which roughly halves the largest step change of
        ``u_ad_mean`` (measured: docs/design.md, "Training", step changes).
        """
        if not self.noises:
            return
        half, noise, fresh = self.draws // 2, self._noise, self._fresh_rows
        self._normals.fill(fresh)
        noise[:half] = fresh[:half]
        np.negative(fresh[:half], out=noise[half:2 * half])
        if self.draws % 2:
            noise[-1] = fresh[-1]

    def get_state(self) -> dict[str, Any]:
        return {"rng": copy.deepcopy(self._rng.bit_generator.state), "noise": self._noise.copy()}

    def set_state(self, state: dict[str, Any]) -> None:
        self._rng.bit_generator.state = copy.deepcopy(state["rng"])
        self._noise[...] = state["noise"]


class DeepLearner:
    """Features, buffer and training of ``dmrac`` / ``sdmrac`` (see the module docstring)."""

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self.arch = Architecture.from_config(config)
        if config.save_weights_file:
            check_save_target(config.save_weights_file)
        self._loaded = bool(config.weights_file)
        if self._loaded:  # read in float64 so that the saved W is resumed exactly
            exact = load_network(config.weights_file, self.arch, config.prior_sigma, np.float64)
            self._loaded_head = exact.head_weights()
            self.net = FeatureNetwork(self.arch, config.prior_sigma, theta=exact.theta,
                                      dtype=config.training_precision)
        else:
            self.net = FeatureNetwork(self.arch, config.prior_sigma, training_rng(config.seed, 0),
                                      dtype=config.training_precision)
        self.optimizer = Adam(self.net.size, config.learning_rate, self.net.dtype)
        self.buffer = KernelBuffer(config.p_max, config.eps_tol, config.kernel_width,
                                   merge="mean" if config.targets == "measured" else "none")
        self.trainer = Trainer(config)
        self._messages: list[tuple[str, str]] = []
        if self.trainer.asynchronous:
            self._messages.append(("info", f"{self.trainer.describe()}; each is swapped in "
                                   f"train_lag = {config.train_lag:g} s of simulated time after "
                                   f"it started"))
            if config.train_lag > config.train_interval:
                self._messages.append((
                    "warning", f"train_lag = {config.train_lag:g} s exceeds train_interval = "
                    f"{config.train_interval:g} s: rounds that fall due while one is in flight "
                    f"are skipped"))
        draws = config.mc_samples if self.arch.bayesian else 1
        self.features = DeepFeatures(self.net.inference(), config.features + 1,
                                     self.net.noise_widths(), draws,
                                     np.random.default_rng([config.seed, NOISE_STREAM]),
                                     config.draw_correlation_time)
        self._W = np.zeros(self.features.size)
        #: The adaptation gain's normalisation ``g`` (module docstring): 1 until the first swap.
        self.gain = 1.0
        #: ``D = diag(g, ..., g, 1)``, the law's per-feature gain scale (module docstring).
        self.gain_scale = np.ones(self.features.size)
        #: The run's start time [s]: rounds fall due at origin + n train_interval.
        self.origin = 0.0
        self._next_round = 1  # a round is due once t - origin >= _next_round * train_interval
        self._apply_at: float | None = None  # when the async round in flight is swapped in [s]
        self._train_count = 0
        self._train_rejected = 0
        self._train_loss = 0.0
        self._bad_data_reported = False
        #: (phi, p, u, h) of the recent steps, plain floats (the sums of the window are short)
        self._window: list[tuple[float, float, float, float]] = []
        #: The weighted mean of |e|^2 of :meth:`_settled`: the zero-started average and its weight.
        self._e2_ema = self._e2_weight = 0.0
        self._closed = False

    # ------------------------------------------------------------------ controller interface
    def initial_weights(self, W0: np.ndarray) -> np.ndarray:
        """``W0`` for a fresh network; the head of a loaded one (scaled into ``|W| <= W_max``)."""
        W = self._into_ball(self._loaded_head) if self._loaded else np.array(W0, dtype=float)
        self._W = W.copy()
        return W

    def observe(self, t: float, x: np.ndarray, target: float, W: np.ndarray,
                command: float = 0.0, h: float = 0.0, revised: float | None = None,
                tracking_error: float = 0.0) -> np.ndarray | None:
        """Record the step of length ``h`` [s] from the state ``x`` with the input ``command``
        [rad/s^2] applied on average over it, ending at ``t`` [s]; return new ``W`` if trained
        features were swapped in.  ``tracking_error`` is ``|x - x_m|`` at ``x``, which a due
        round waits on (``swap_error_ratio``, module docstring).

        ``target`` is the MRGeN target of the step (stored with ``targets = mrgen``); with
        ``targets = measured`` the point comes from :meth:`_measured_point`.  ``revised``, if
        given, replaces the input of the previous step (``hedging = measured``: what the
        actuator applied is known one step later).
        """
        self._W = np.array(W, dtype=float)
        if revised is not None and self._window:
            phi_prev, p_prev, _, h_prev = self._window[-1]
            self._window[-1] = (phi_prev, p_prev, float(revised), h_prev)
        point = self._measured_point(x, command, h) if self.config.targets == "measured" else (
            x, target)
        if point is None:
            pass  # the measurement window is not full yet
        elif math.isfinite(point[1]) and all(map(math.isfinite, point[0].tolist())):
            self.buffer.offer(*point)
        elif not self._bad_data_reported:
            x, target = point
            self._bad_data_reported = True
            self._messages.append(("warning", f"non-finite data point at t = {t:g} s (x = {x}, "
                                   f"target = {target}) not stored; further ones are not reported"))
        new_w = None
        t_tol = t + _TIME_TOL * max(1.0, abs(t))
        if self._apply_at is not None and t_tol >= self._apply_at:
            self._apply_at = None
            new_w = self._swap_in(t, x)
        interval = self.config.train_interval
        elapsed = t_tol - self.origin
        due = self._next_round * interval
        settled = self._settled(tracking_error, h)
        ready = settled and self._apply_at is None  # and no async round is in flight
        if elapsed >= due and (ready or elapsed >= due + interval):
            if self.buffer.size and elapsed - h >= due:  # it waited (module docstring)
                why = "the tracking error settled" if ready else "one train_interval"
                self._messages.append(("info", f"training round due at t = "
                                       f"{self.origin + due:g} s starts at t = {t:g} s, after "
                                       f"{why} (|e| = {tracking_error:.3g})"))
            self._next_round = max(self._next_round, math.floor(elapsed / interval)) + 1
            new_w = self._start_round(t, x, new_w) if self.buffer.size else new_w
        return new_w

    def _settled(self, error: float, h: float) -> bool:
        """Whether ``|e|^2 = error^2`` is at most ``swap_error_ratio^2`` times its mean over the
        steps before this one, then take this step into the mean.

        The mean is exponentially weighted with the time constant ``train_interval``
        (weight ``a = 1 - exp(-h / train_interval)`` for a step of ``h`` seconds) and
        normalised by the sum of its weights, so it is unbiased from the first step on.
        Before any step (no weight) the error counts as settled.
        """
        ratio, e2 = self.config.swap_error_ratio, error * error
        settled = (not ratio or self._e2_weight <= 0.0
                   or e2 <= ratio * ratio * self._e2_ema / self._e2_weight)
        if h > 0.0:
            a = -math.expm1(-h / self.config.train_interval)
            self._e2_ema += a * (e2 - self._e2_ema)
            self._e2_weight += a * (1.0 - self._e2_weight)
        return settled

    def set_config(self, config: ControllerConfig) -> None:
        """Take the controller's retuned configuration (:meth:`AdaptiveController.retune`), here
        and in the trainer."""
        self.config = config
        self.trainer.config = config

    def stats(self) -> dict[str, Any]:
        return {"buffer_size": self.buffer.size, "train_count": self._train_count,
                "train_rejected": self._train_rejected, "train_loss": self._train_loss}

    def drain_messages(self) -> list[tuple[str, str]]:
        messages, self._messages = self._messages, []
        return messages

    def close(self, save: bool = True) -> None:
        """Stop a background round (waiting at most ``CLOSE_TIMEOUT``); save the network if
        ``save`` and ``save_weights_file`` is set.

        The saved head is the current ``W`` in float64 (whatever the training
        precision: the refitted ``W`` is not a float32 number), so loading the
        file resumes with the features and weights in use at the end exactly.
        A failed save is reported as an error message, never raised (this runs
        at FMI terminate); the background work is stopped first in any case.
        """
        if self._closed:
            return
        self._closed = True
        if not self.trainer.close(CLOSE_TIMEOUT):
            self._messages.append(("warning", f"the training thread did not stop within "
                                   f"{CLOSE_TIMEOUT:g} s and was abandoned"))
        path = self.config.save_weights_file
        if save and path:
            saved = FeatureNetwork(self.arch, self.net.prior_sigma,
                                   theta=self.net.theta.astype(np.float64))
            saved.set_head(self._W)
            try:
                save_network(path, saved)
            except (OSError, RuntimeError, WeightsFileError) as exc:
                self._messages.append(("error", f"save_weights_file: could not save the network "
                                       f"to {path!r}: {exc}"))
            else:
                self._messages.append(("info", f"network saved to {path!r}"))

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict[str, Any]:
        """A copy of everything that determines the future outputs, as plain data.

        Only dicts, lists, strings, numbers and numpy arrays (what
        :mod:`fmu_common.state_codec` serialises); no tensors or objects.

        With the ``async`` trainer, a round in flight is first waited for (at
        most ``STATE_TIMEOUT``); its result, not yet swapped in, is part of the
        state and is swapped in at the next :meth:`observe` both here and after
        :meth:`set_state`, so both continue identically.
        """
        if not self.trainer.wait(STATE_TIMEOUT):
            raise RuntimeError(f"the training round did not finish within {STATE_TIMEOUT:g} s; "
                               f"cannot capture the learner state")
        return {
            "version": STATE_VERSION,
            "architecture": self.arch.as_dict(),
            "net": self.net.state_arrays(),
            "optimizer": self.optimizer.state_arrays(),
            "buffer": self.buffer.get_state(),
            "features": self.features.get_state(),
            "trainer": self.trainer.get_state(),
            "W": self._W.copy(),
            "gain": self.gain,
            "e2_mean": [self._e2_ema, self._e2_weight],
            "next_round": self._next_round,
            "apply_at": self._apply_at,
            "train_count": self._train_count,
            "train_rejected": self._train_rejected,
            "train_loss": self._train_loss,
            "bad_data_reported": self._bad_data_reported,
            "window": [[np.array(step[:2]), step[2], step[3]] for step in self._window],
        }

    def state_schema(self) -> Schema:
        """What :meth:`set_state` accepts (:mod:`fmu_common.state_schema`): the fields of
        :meth:`get_state`, with this learner's architecture and shapes."""
        net, optimizer = like(self.net.state_arrays()), like(self.optimizer.state_arrays())
        counter = integer(0)
        return record({
            "version": equal(STATE_VERSION), "architecture": equal(self.arch.as_dict()),
            "net": net, "optimizer": optimizer, "buffer": self.buffer.state_schema(),
            "features": like(self.features.get_state()),
            "trainer": self.trainer.state_schema(net, optimizer), "W": like(self._W),
            "gain": finite, "e2_mean": items(real, real), "next_round": counter,
            "apply_at": optional(finite), "train_count": counter, "train_rejected": counter,
            "train_loss": real, "bad_data_reported": boolean,
            "window": list_of(items(array("float64", (2,)), real, real))})

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`get_state` result of a learner with the same configuration."""
        if state.get("version") != STATE_VERSION or state.get("architecture") != self.arch.as_dict():
            raise ValueError(f"learner state of version {state.get('version')!r} for "
                             f"{state.get('architecture')!r} does not fit {self.arch.describe()}")
        if not self.trainer.wait(STATE_TIMEOUT):
            raise RuntimeError("a training round is still running; cannot restore the state")
        self.net.load_state_arrays(state["net"])
        self.optimizer.load_state_arrays(state["optimizer"])
        self.buffer.set_state(state["buffer"])
        self.features.set_network(self.net.inference())
        self.features.set_state(state["features"])
        self.trainer.set_state(state["trainer"])
        self._W = state["W"].copy()
        self._set_gain(float(state["gain"]))
        self._e2_ema, self._e2_weight = (float(v) for v in state["e2_mean"])
        self._next_round = int(state["next_round"])
        self._apply_at = None if state["apply_at"] is None else float(state["apply_at"])
        self._train_count = int(state["train_count"])
        self._train_rejected = int(state["train_rejected"])
        self._train_loss = float(state["train_loss"])
        self._bad_data_reported = bool(state["bad_data_reported"])
        self._window = [(float(x[0]), float(x[1]), float(u), float(h))
                        for x, u, h in state["window"]]

    # ------------------------------------------------------------------ rounds
    # A round and its swap-in are the learner's only work with large products: one BLAS
    # thread there (fmu_controller.blas_threads), none of its cost at the other steps.
    @one_blas_thread
    def _swap_in(self, t: float, x: np.ndarray) -> np.ndarray | None:
        return self._finish(self.trainer.collect(), t, x)  # computed here if still running

    @one_blas_thread
    def _start_round(self, t: float, x: np.ndarray, new_w: np.ndarray | None) -> np.ndarray | None:
        if self._apply_at is not None:
            self._messages.append(("info", f"training round due at t = {t:g} s skipped: the "
                                   f"previous round is swapped in at t = {self._apply_at:g} s "
                                   f"(train_lag > train_interval)"))
            return new_w
        result = self.trainer.start(self.net, self.optimizer, self._W, self.buffer.data_x,
                                    self.buffer.y, t)
        if result is None:  # async: swapped in train_lag later
            self._apply_at = t + self.config.train_lag
            return new_w
        return self._finish(result, t, x)

    def _finish(self, result: RoundResult, t: float, x: np.ndarray) -> np.ndarray | None:
        """Swap in an accepted round (returning the new ``W``, refitted at the current state
        ``x``) or count a rejected one."""
        when = f"at t = {result.started_at:g} s"
        if result.started_at != t:
            when += f" (applied at t = {t:g} s)"
        if result.warning is not None:
            self._messages.append(("warning", result.warning))
        error, W = result.error, None
        if error is None and result.net is not None and result.optimizer is not None:
            new = result.net.inference()
            W = refit_head(self.features.network, new, self.features.noises,
                           self.buffer.data_x, self.buffer.y, x, self._W)
            gain = self.gain * gain_ratio(self.features.network, new, self.features.noises,
                                          self.buffer.data_x, x)
            if not np.isfinite(W).all():
                error = f"the refitted output weights are not finite (state x = {x})"
        if W is None or error is not None:
            self._train_rejected += 1
            self._messages.append(("warning", f"training round {result.index} {when} rejected: "
                                   f"{error}; the previous features stay in use"))
            return None
        self.net, self.optimizer = result.net, result.optimizer
        self.features.set_network(new)
        self._set_gain(gain)
        self._W = self._into_ball(W)
        self._train_count += 1
        self._train_loss = result.loss
        self._messages.append(("info", f"training round {result.index} {when}: loss "
                               f"{result.loss:.4g}, {self.config.train_steps} steps, buffer "
                               f"{result.points} points"))
        return self._W.copy()

    def _set_gain(self, gain: float) -> None:
        self.gain = gain
        self.gain_scale = np.full(self.features.size, gain)
        self.gain_scale[-1] = 1.0  # the constant feature keeps Gamma

    def _measured_point(self, x: np.ndarray, command: float,
                        h: float) -> tuple[np.ndarray, float] | None:
        """The measured data point ``(x, y)`` of the last ``target_window`` seconds, or ``None``
        while the window is not yet full; then the oldest step leaves the window.

        Over steps ``i = 0 .. n-1`` of lengths ``h_i`` with the actuator's output averaging
        ``u_i`` over step ``i`` (the command itself without hedging, see
        :mod:`fmu_controller.hedging`), ``p_n - p_0 = sum_i h_i (u_i + mean Delta over step i)``, so
        ``y = (p_n - p_0) / T - sum_i h_i u_i / T`` (``T = sum_i h_i``) is the time average of
        ``Delta`` over the window [rad/s^2], exact whatever ``Delta`` is; it is assigned to the
        mean of the window's states ``x_0 .. x_n``.  Sensor noise of std ``s`` on ``p`` adds
        ``s sqrt(2) / T`` to it.
        """
        window = self._window
        x0, x1 = x.tolist()
        window.append((x0, x1, float(command), float(h)))
        span = impulse = phi = p = 0.0
        for step_phi, step_p, step_u, step_h in window[:-1]:  # each sum in the window's order
            span += step_h
            impulse += step_u * step_h
            phi += step_phi
            p += step_p
        if span < self.config.target_window * (1.0 - _TIME_TOL):
            return None
        phi += x0
        p += x1
        n = len(window)
        y = (window[-1][1] - window[0][1] - impulse) / span
        del window[0]
        return np.array([phi / n, p / n]), y

    def _into_ball(self, W: np.ndarray) -> np.ndarray:
        """``W`` scaled onto ``|W| = W_max`` if it lies outside the projection ball."""
        norm = float(np.linalg.norm(W))
        return W * (self.config.W_max / norm) if norm > self.config.W_max else W
