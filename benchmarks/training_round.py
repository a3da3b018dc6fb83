"""A training round in C against the numpy reference, side by side in one process.

For the paper network (``sdmrac``, 2-100-200-10 tanh, float32 unless
``--precision``) and buffers of ``--points`` points, one round
(:func:`fmu_controller.training_round.train_round`, ``train_steps`` Adam steps)
alternately with the kernel and with ``SDMRAC_KERNEL=numpy``, on the same
inputs and random stream, ``--repeat`` times; prints the median time of each,
their ratio and the round's FLOP floor (:func:`benchmarks.bench_floor.round_floor`:
the same matrix products alone, in numpy), and how far the two rounds'
parameters end apart.  ``--paper-run`` instead times all the rounds of the 100 s paper run
(in process, ``trainer = sync``), alternately on either path, and prints the best of each.
BLAS runs on one thread, as in the controller.

    python benchmarks/training_round.py [--points 3 10 30 100 200] [--paper-run]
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
    select_path(reference)
    trained = net.copy()
    optimizer = Adam(net.size, config.learning_rate, net.dtype)
    start = time.perf_counter()
    train_round(trained, optimizer, x, y, config, training_rng(config.seed, 1))
    return time.perf_counter() - start, trained


def select_path(reference: bool) -> None:
    if reference:
        os.environ[kernel.ENVIRONMENT] = "numpy"
    else:
        os.environ.pop(kernel.ENVIRONMENT, None)


def paper_run_rounds(repeat: int) -> None:
    """Total time of the paper run's training rounds, kernel against numpy."""
    from cosim.inprocess import run_inprocess
    from fmu_common.scenarios import get_scenario
    from fmu_controller import training_schedule

    spent: list[float] = []
    train = training_schedule.train_round

    def timed(*args, **kwargs):
        start = time.perf_counter()
        try:
            return train(*args, **kwargs)
        finally:
            spent.append(time.perf_counter() - start)

    training_schedule.train_round = timed
    totals: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(repeat):
        for reference in (False, True):
            select_path(reference)
            spent.clear()
            run_inprocess(get_scenario("paper"), 0.01, {"mode": "sdmrac", "trainer": "sync"})
            totals[reference].append(sum(spent))
    select_path(False)
    k, n = min(totals[False]), min(totals[True])
    print(f"paper run, {len(spent)} rounds, best of {repeat}: kernel {k:.3f} s, numpy {n:.3f} s, "
          f"numpy / kernel {n / k:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, nargs="+", default=[3, 10, 30, 100, 200])
    parser.add_argument("--precision", choices=("float32", "float64"), default="float32")
    parser.add_argument("--mode", choices=("sdmrac", "dmrac"), default="sdmrac")
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--paper-run", action="store_true")
    args = parser.parse_args()
    if kernel.library() is None:
        raise SystemExit("no C kernel on this machine")
    if args.paper_run:
        paper_run_rounds(min(args.repeat, 3))
        return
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
        select_path(False)
        moved = float(np.abs(ref_theta - net.theta).max())
        apart = float(np.abs(theta.astype(float) - ref_theta).max()) / moved
        k, n = (statistics.median(times[r]) * 1e3 for r in (False, True))
        floor = round_floor(arch.widths, training_rows(points, config.batch_size, True),
                            config.train_steps, args.precision, arch.bayesian, repeats=50) * 1e3
        print(f"{points} | {k:.1f} | {n:.1f} | {n / k:.2f} | {floor:.1f} | {k / floor:.2f} | "
              f"{apart:.1e}")


if __name__ == "__main__":
    main()
