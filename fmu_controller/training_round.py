"""One training round of the feature network: loss, gradients, Adam, the round's random stream.

One round fits the network to a snapshot of the buffer ``{(x_i, y_i)}_{i=1..M}``
with ``train_steps`` Adam steps (:class:`Adam`, learning rate
``learning_rate``), each on a minibatch: the whole buffer, every point once,
while ``M <= batch_size``; else ``batch_size`` indices drawn uniformly with
replacement.  Loss per step (``f`` is the network output for one draw of the
features per row, ``s`` the likelihood standard deviation ``noise_sigma``
[rad/s^2])::

    sdmrac:  L = mean_b (y_b - f(x_b))^2 / (2 s^2) + kl_weight KL(q || p) / M
    dmrac:   L = mean_b (y_b - f(x_b))^2 + l2_weight ||theta||^2

The ``sdmrac`` loss is the negative ELBO per data point (Blundell et al. 2015)
without the constant ``log(s sqrt(2 pi))`` of the Gaussian likelihood, so it is
never negative; ``theta`` in ``dmrac`` is every network parameter, head included.
The reported loss of a round is the mean of its step losses.

Why the whole buffer when it is small: a kernel buffer holds few points (3 to
30 in the paper run, the budget is ``p_max`` = 200), and ``batch_size`` rows
drawn from it mostly repeat points.  For ``dmrac`` the repeats only add
sampling noise to the exact gradient of the buffer; for ``sdmrac`` each point
then gets one draw of the weight noise per step, the estimator of Blundell et
al. 2015, instead of ``batch_size / M`` of them.  Both estimate the same
loss, and a round costs ``M / batch_size`` of the matrix products; RMS
``e_phi`` stays within 1 % and the final model error is the same or lower
(measured:
docs/design.md, "Training", whole buffer or drawn minibatches).

The randomness of round ``n`` (minibatches and the noise of the local
reparameterisation) comes from a numpy ``Generator`` seeded from
``(seed, n)`` (:func:`training_rng`), so a round's result depends only on its
inputs, whichever thread or process runs it and whenever.  Each step draws its
minibatch indices (``Generator.integers``), then its noise, standard normals made
from the generator's raw words (:class:`~fmu_controller.normals.StandardNormals`,
in C where the kernel is available, else by its numpy reference).  Scheduling the
rounds (synchronous, or in the background) is :mod:`fmu_controller.training_schedule`'s job.

Each step's loss, gradient and Adam update run in C
(:class:`~fmu_controller.training_kernel.TrainingKernel`) where the kernel is
available, on the same minibatches and noise (the normals of the two paths agree
to a few double ulp, :mod:`fmu_controller.normals`); the numpy code
(:meth:`FeatureNetwork.loss_and_gradient`, :meth:`Adam.step`) is the
reference implementation, selected by ``SDMRAC_KERNEL=numpy``.
"""
from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np

from .config import ControllerConfig
from .network import FeatureNetwork, Objective
from .normals import StandardNormals
from .training_kernel import TrainingKernel

#: Key of the training streams of :func:`training_rng` (other streams use other keys).
TRAIN_STREAM = 0x7472


class Adam:
    """Adam (Kingma and Ba 2015) over a flat parameter vector, the update of ``torch.optim.Adam``
    with its defaults (no weight decay, no AMSGrad)::

        t += 1;  m = b1 m + (1 - b1) g;  v = b2 v + (1 - b2) g^2
        theta -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)

    with ``b1 = 0.9``, ``b2 = 0.999``, ``eps = 1e-8``.  The tests check it
    against ``torch.optim.Adam``.
    """

    BETA1 = 0.9
    BETA2 = 0.999
    EPS = 1e-8

    def __init__(self, size: int, learning_rate: float, dtype: Any = np.float64) -> None:
        self.learning_rate = float(learning_rate)
        self.step_count = 0
        self.exp_avg = np.zeros(size, dtype=dtype)
        self.exp_avg_sq = np.zeros(size, dtype=dtype)
        self._tmp = np.empty(size, dtype=dtype)

    def step(self, theta: np.ndarray, grad: np.ndarray) -> None:
        """One update of ``theta`` in place from the gradient ``grad``."""
        self.step_count += 1
        t, b1, b2, tmp = self.step_count, self.BETA1, self.BETA2, self._tmp
        m, v = self.exp_avg, self.exp_avg_sq
        m *= b1
        np.multiply(grad, 1.0 - b1, out=tmp)
        m += tmp
        v *= b2
        np.multiply(grad, grad, out=tmp)
        tmp *= 1.0 - b2
        v += tmp
        np.sqrt(v, out=tmp)
        tmp /= math.sqrt(1.0 - b2 ** t)
        tmp += self.EPS
        np.divide(m, tmp, out=tmp)
        tmp *= self.learning_rate / (1.0 - b1 ** t)
        theta -= tmp

    def copy(self) -> "Adam":
        twin = Adam(self.exp_avg.size, self.learning_rate, self.exp_avg.dtype)
        twin.step_count = self.step_count
        twin.exp_avg[...] = self.exp_avg
        twin.exp_avg_sq[...] = self.exp_avg_sq
        return twin

    def state_arrays(self) -> dict[str, Any]:
        """Step count and moments (float64 copies) as plain data; the learning rate comes
        from the configuration."""
        return {"step": self.step_count, "exp_avg": self.exp_avg.astype(np.float64),
                "exp_avg_sq": self.exp_avg_sq.astype(np.float64)}

    def load_state_arrays(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`state_arrays` for an optimizer of the same size."""
        for name in ("exp_avg", "exp_avg_sq"):
            if np.shape(state[name]) != self.exp_avg.shape:
                raise ValueError(f"optimizer state {name} has shape {np.shape(state[name])}, "
                                 f"the network has {self.exp_avg.size} parameters")
        self.step_count = int(state["step"])
        self.exp_avg[...] = state["exp_avg"]
        self.exp_avg_sq[...] = state["exp_avg_sq"]


def training_rng(seed: int, index: int) -> np.random.Generator:
    """The random stream of round ``index`` (0: the network's initialisation)."""
    return np.random.default_rng([seed, TRAIN_STREAM, index])


def objective(config: ControllerConfig, points: int, bayesian: bool) -> Objective:
    """The loss weights of the module docstring for a buffer of ``points`` points."""
    if bayesian:
        return Objective(nll_scale=0.5 / config.noise_sigma ** 2,
                         kl_scale=config.kl_weight / points)
    return Objective(nll_scale=1.0, l2_weight=config.l2_weight)


class _ReferenceStep:
    """The numpy reference of :class:`~fmu_controller.training_kernel.TrainingKernel`."""

    def __init__(self, net: FeatureNetwork) -> None:
        self.net = net

    def loss_and_gradient(self, x: np.ndarray, y: np.ndarray, noise: np.ndarray,
                          noises: list[np.ndarray], objective: Objective) -> float:
        return self.net.loss_and_gradient(x, y, noises, objective)

    def adam_step(self, optimizer: Adam) -> None:
        optimizer.step(self.net.theta, self.net.grad)


def train_round(net: FeatureNetwork, optimizer: Adam, x: np.ndarray, y: np.ndarray,
                config: ControllerConfig, rng: np.random.Generator,
                stop: threading.Event | None = None) -> float:
    """Train ``net`` in place on ``(x, y)`` (see the module docstring); return the mean step loss.

    Returns early (with the mean so far) if ``stop`` is set, and ``nan`` as soon
    as a step loss is not finite.
    """
    x = np.ascontiguousarray(x, dtype=net.dtype)
    y = np.ascontiguousarray(y, dtype=net.dtype)
    m = y.shape[0]
    whole = m <= config.batch_size  # the minibatch is the buffer (module docstring)
    batch = m if whole else config.batch_size
    loss_weights = objective(config, m, net.arch.bayesian)
    widths = net.noise_widths()
    noise = np.empty(batch * sum(widths), dtype=net.dtype)
    noises, offset = [], 0
    for width in widths:  # one (batch, n_l) view per layer into one buffer
        noises.append(noise[offset:offset + batch * width].reshape(batch, width))
        offset += batch * width
    xb, yb = (x, y) if whole else (np.empty((batch, x.shape[1]), net.dtype),
                                   np.empty(batch, net.dtype))
    compute = TrainingKernel.create(net) or _ReferenceStep(net)
    normals = StandardNormals(rng)
    total = 0.0
    steps = 0
    for _ in range(config.train_steps):
        if stop is not None and stop.is_set():
            break
        if not whole:
            idx = rng.integers(m, size=batch)
        if widths:
            normals.fill(noise)
        if not whole:
            np.take(x, idx, axis=0, out=xb)
            np.take(y, idx, out=yb)
        value = compute.loss_and_gradient(xb, yb, noise, noises, loss_weights)
        if not np.isfinite(value):
            return float("nan")
        compute.adam_step(optimizer)
        total += value
        steps += 1
    return total / steps if steps else float("nan")
