"""A training round in C against the numpy reference, side by side in one process.

For the paper network (``sdmrac``, 2-100-200-10 tanh, float32 unless
``--precision``) and buffers of ``--points`` points, one round
(:func:`fmu_controller.training_round.train_round`, ``train_steps`` Adam steps)
alternately with the kernel and with ``SDMRAC_KERNEL=numpy``, on the same
inputs and random stream, ``--repeat`` times; prints the median time of each,
their ratio and the round's FLOP floor (:func:`benchmarks.bench_floor.round_floor`:
the same matrix products alone, in numpy), and how far the two rounds'
parameters end apart.  BLAS runs on one thread, as in the controller.

    OPENBLAS_NUM_THREADS=1 python benchmarks/training_round.py [--points 3 10 30 100 200]
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from benchmarks.bench_floor import round_floor, training_rows  # noqa: E402
from fmu_controller import kernel  # noqa: E402
from fmu_controller.config import ControllerConfig  # noqa: E402
from fmu_controller.network import Architecture, FeatureNetwork  # noqa: E402
from fmu_controller.training_round import Adam, train_round, training_rng  # noqa: E402


def timed_round(config: ControllerConfig, net: FeatureNetwork, x: np.ndarray, y: np.ndarray,
                reference: bool) -> tuple[float, FeatureNetwork]:
    """Wall time [s] of one round on a copy of ``net``, and the trained copy."""
    if reference:
        os.environ[kernel.ENVIRONMENT] = "numpy"
    else:
        os.environ.pop(kernel.ENVIRONMENT, None)
    trained = net.copy()
    optimizer = Adam(net.size, config.learning_rate, net.dtype)
    start = time.perf_counter()
    train_round(trained, optimizer, x, y, config, training_rng(config.seed, 1))
    return time.perf_counter() - start, trained


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, nargs="+", default=[3, 10, 30, 100, 200])
    parser.add_argument("--precision", choices=("float32", "float64"), default="float32")
    parser.add_argument("--mode", choices=("sdmrac", "dmrac"), default="sdmrac")
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    if kernel.library() is None:
        raise SystemExit("no C kernel on this machine")
    config = ControllerConfig.from_values({"mode": args.mode,
                                           "training_precision": args.precision})
    arch = Architecture.from_config(config)
    net = FeatureNetwork(arch, config.prior_sigma, training_rng(config.seed, 0),
                         dtype=args.precision)
    rng = np.random.default_rng(1)
    print(f"{arch.describe()}, {args.precision}, {config.train_steps} steps, batch_size "
          f"{config.batch_size}; medians of {args.repeat} alternating rounds")
    print("points | kernel [ms] | numpy [ms] | numpy / kernel | FLOP floor [ms] | "
          "kernel / floor | max |theta_kernel - theta_numpy| / max |step|")
    for points in args.points:
        x = rng.uniform(-0.5, 0.5, (points, 2))
        y = np.sin(3.0 * x[:, 0]) + x[:, 1]
        times: dict[bool, list[float]] = {False: [], True: []}
        for _ in range(args.repeat):
            for reference in (False, True):
                seconds, trained = timed_round(config, net, x, y, reference)
                times[reference].append(seconds)
                if reference:
                    ref_theta = trained.theta
                else:
                    theta = trained.theta
        os.environ.pop(kernel.ENVIRONMENT, None)
        moved = float(np.abs(ref_theta - net.theta).max())
        apart = float(np.abs(theta.astype(float) - ref_theta).max()) / moved
        k, n = (statistics.median(times[r]) * 1e3 for r in (False, True))
        floor = round_floor(arch.widths, training_rows(points, config.batch_size, True),
                            config.train_steps, args.precision, arch.bayesian, repeats=50) * 1e3
        print(f"{points} | {k:.1f} | {n:.1f} | {n / k:.2f} | {floor:.1f} | {k / floor:.2f} | "
              f"{apart:.1e}")


if __name__ == "__main__":
    main()
