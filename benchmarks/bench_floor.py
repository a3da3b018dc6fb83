"""Floors for ``sdmrac bench``: the numpy work a step or a training round cannot avoid, timed alone.

Written with plain numpy from the equations, not with the project's
controller code, so they are a yardstick that does not move when that code
does; they import numpy only (a benchmark process that loads FMUs of another
revision must not import the project's FMU packages, see
:mod:`fmu_common.provenance`).

* :func:`step_floor`: ``N`` feature draws of the deep network at one state
  plus the law, in the way one would first write it: one call for the noise
  ``eps ~ N(0, I)`` of all draws and layers, per Bayesian layer
  ``a = x mu + mu_b + sqrt(x^2 sigma^2 + sigma_b^2) eps`` and ``h = tanh(a)``
  (``a = x W + b`` for a deterministic layer), then
  ``u_ad = W^T [h_1, 1]``, ``u_ad_mean = W^T mean_i [h_i, 1]``,
  ``delta_a = -Kx x + kr r - u_ad`` and the Euler step of
  ``W_dot = Gamma mean_i [h_i, 1] e^T P B``.
* :func:`kernel_floor`: the same ``N`` draws by the controller's C kernel alone
  (:class:`fmu_controller.kernel.FeatureKernel`, one ctypes call): what a step's forward pass
  costs without Python around it.  It is the one floor that uses the project's code (this
  tree's kernel, imported only when called, after a run's FMUs are done).
* :func:`round_floor`, the FLOP floor of a training round: only the matrix
  products of ``train_steps`` steps on ``rows`` rows, per Bayesian layer
  ``x mu`` and ``x^2 sigma^2`` forward, ``x^T g_a`` and ``(x^2)^T g_v``
  backward and, for all but the first layer, ``g_v (sigma^2)^T`` and
  ``g_a mu^T`` (a deterministic layer: one product forward, ``x^T g_a`` and
  ``g_a W^T`` backward), and the head's ``h w``.

Both are medians of many timed repetitions (``time.perf_counter`` around
each), the statistic the benchmark uses for the measured steps, so a
figure divided by its floor compares like with like on a busy machine.
"""
from __future__ import annotations

import time
from typing import Sequence

import numpy as np


def _median_time(func, repeats: int) -> float:
    """Median wall time [s] of ``func()`` over ``repeats`` calls (after one warm-up call)."""
    func()
    clock = time.perf_counter
    times = np.empty(repeats)
    for i in range(repeats):
        t0 = clock()
        func()
        times[i] = clock() - t0
    return float(np.median(times))


def _layers(widths: Sequence[int], dtype, bayesian: bool, rng: np.random.Generator):
    layers = []
    for n_in, n_out in zip(widths[:-1], widths[1:]):
        bound = 1.0 / np.sqrt(n_in)
        mu = rng.uniform(-bound, bound, (n_in, n_out)).astype(dtype)
        b = rng.uniform(-bound, bound, n_out).astype(dtype)
        var = np.full((n_in, n_out), (0.1 * bound) ** 2, dtype) if bayesian else None
        var_b = np.full(n_out, (0.1 * bound) ** 2, dtype) if bayesian else None
        layers.append((mu, b, var, var_b))
    return layers


def step_floor(widths: Sequence[int], draws: int, dtype="float64", bayesian: bool = True,
               repeats: int = 2000) -> float:
    """Median time [s] of one control step's unavoidable numpy work (module docstring) for a
    network of layer ``widths`` ``(2, n_1, ..., k)`` and ``draws`` feature draws."""
    rng = np.random.default_rng(0)
    dtype = np.dtype(dtype)
    layers = _layers(widths, dtype, bayesian, rng)
    n = draws if bayesian else 1
    sizes = [n * w for w in widths[1:]] if bayesian else []
    W = rng.uniform(-0.5, 0.5, widths[-1] + 1)
    Kx, kr, gamma_h, PB = np.array([4.0, 2.0]), 4.0, 10.0 * 0.01, np.array([0.125, 0.3125])
    state = {"W": W}

    def step() -> float:
        phi, p, r = 0.1, -0.2, 1.0
        eps = rng.standard_normal(sum(sizes), dtype=dtype) if bayesian else None
        h, offset = np.array([[phi, p]], dtype), 0
        for (mu, b, var, var_b), size in zip(layers, sizes or [0] * len(layers)):
            if bayesian:
                noise = eps[offset:offset + size].reshape(n, -1)
                offset += size
                h = np.tanh(h @ mu + b + np.sqrt((h * h) @ var + var_b) * noise)
            else:
                h = np.tanh(h @ mu + b)
        phi_all = np.concatenate([h, np.ones((h.shape[0], 1))], axis=1)
        w = state["W"]
        u_ad = float(phi_all[0] @ w)
        phi_mean = phi_all.mean(axis=0)
        float(phi_mean @ w)  # u_ad_mean
        x = np.array([phi, p])
        delta_a = float(-Kx @ x + kr * r - u_ad)
        e = x - np.array([0.1, -0.1])
        state["W"] = w + gamma_h * float(e @ PB) * phi_mean
        return delta_a

    return _median_time(step, repeats)


def kernel_floor(widths: Sequence[int], draws: int, bayesian: bool = True,
                 repeats: int = 2000) -> float | None:
    """Median time [s] of the C kernel's ``draws`` feature draws (float32) at one state for a
    network of layer ``widths``; ``None`` where the kernel is not available."""
    from fmu_controller import kernel

    rng = np.random.default_rng(0)
    layers = _layers(widths, np.float32, bayesian, rng)
    features = kernel.FeatureKernel.create(layers, "tanh")
    if features is None:
        return None
    n = draws if bayesian else 1
    noises = [rng.standard_normal((n, w), dtype=np.float32) for w in widths[1:]] if bayesian else []
    return _median_time(lambda: features.basis_draws(0.1, -0.2, noises), repeats)


def round_floor(widths: Sequence[int], rows: int, steps: int, dtype="float32",
                bayesian: bool = True, repeats: int = 200) -> float:
    """Time [s] of the matrix products of one training round (module docstring): ``steps``
    times the median time of one step's products on ``rows`` rows."""
    rng = np.random.default_rng(0)
    dtype = np.dtype(dtype)
    layers = _layers(widths, dtype, bayesian, rng)
    xs = [rng.standard_normal((rows, n_in)).astype(dtype) for n_in in widths[:-1]]
    squares = [x * x for x in xs]
    gs = [rng.standard_normal((rows, n_out)).astype(dtype) for n_out in widths[1:]]
    features = rng.standard_normal((rows, widths[-1])).astype(dtype)
    head, residual = rng.standard_normal(widths[-1]).astype(dtype), gs[-1][:, 0].copy()

    def one_step() -> None:
        for i, ((mu, _, var, _), x, sq, g) in enumerate(zip(layers, xs, squares, gs)):
            x @ mu
            x.T @ g
            if i > 0:
                g @ mu.T
            if bayesian:
                sq @ var
                sq.T @ g
                if i > 0:
                    g @ var.T
        features @ head
        residual @ features

    return steps * _median_time(one_step, repeats)


def training_rows(points: int, batch_size: int, whole_buffer: bool) -> int:
    """The rows of a round's minibatches for a buffer of ``points``: the whole buffer while it
    is no larger than a batch (:mod:`fmu_controller.training_round`; ``whole_buffer``, this
    revision), else ``batch_size`` (and always, before that rule)."""
    return min(points, batch_size) if whole_buffer else batch_size


def measure_floors(network: dict, buffer_at_rounds: Sequence[int] = ()) -> dict:
    """The floors of a run of the controller ``network`` (see :func:`benchmarks.bench.network_spec`):
    ``step_us`` in float32 and float64, ``kernel_us`` (:func:`kernel_floor`), ``round_ms`` of a round on ``batch_size`` rows, and
    ``training_s``, the FLOP floor of all the run's rounds (buffer sizes ``buffer_at_rounds``;
    left out if ``network["whole_buffer"]`` is ``None``)."""
    widths, bayesian = network["widths"], network["bayesian"]
    floors = {"step_us": {dt: step_floor(widths, network["draws"], dt, bayesian) * 1e6
                          for dt in ("float32", "float64")}}
    kernel_s = kernel_floor(widths, network["draws"], bayesian)
    floors["kernel_us"] = None if kernel_s is None else kernel_s * 1e6
    cache: dict[int, float] = {}

    def round_s(rows: int) -> float:
        if rows not in cache:
            cache[rows] = round_floor(widths, rows, network["train_steps"], network["precision"],
                                      bayesian, repeats=100)
        return cache[rows]

    floors["round_ms"] = round_s(network["batch_size"]) * 1e3
    whole_buffer = network.get("whole_buffer")
    if whole_buffer is not None:  # None: the rows another revision's rounds use are unknown
        floors["training_s"] = sum(round_s(training_rows(m, network["batch_size"], whole_buffer))
                                   for m in buffer_at_rounds)
    return floors
