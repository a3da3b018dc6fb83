"""What limiting BLAS to one thread costs and gains: a user's fmpy script, busy and quiet machine.

1. The price of entering and leaving the limit (``fmu_controller.blas_threads``)
   against ``threadpoolctl.threadpool_limits(1)`` and a cached
   ``ThreadpoolController.limit``, per call, with the host at 2 BLAS threads.
2. ``examples/fmpy_closed_loop.py`` (a plain fmpy script: no project import, no
   ``OPENBLAS_NUM_THREADS``), ``sdmrac`` over ``--stop-time`` seconds, run
   alternately with the controller FMU of ``--before`` (built without the
   limit) and of ``--after``, and with ``--after`` under
   ``OPENBLAS_NUM_THREADS=1`` (what the ``sdmrac`` CLI sets), while ``--load``
   processes keep the cores busy.  Prints the median wall and user time.

    python benchmarks/blas_threads.py --before OLD_DIR --after build/fmus [--load 2] [--repeat 3]
"""
from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy  # noqa: F401  (loads OpenBLAS before the threads are set)
from threadpoolctl import ThreadpoolController, threadpool_limits

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "fmpy_closed_loop.py"


def limit_costs(n: int = 2000) -> dict[str, float]:
    """Microseconds per enter + leave of each way of limiting, host at 2 threads."""
    from fmu_controller import blas_threads

    threadpool_limits(2, user_api="blas")
    controller = ThreadpoolController()
    costs = {}
    for name, limit in (("threadpoolctl.threadpool_limits(1)", lambda: threadpool_limits(1, user_api="blas")),
                        ("cached ThreadpoolController.limit", lambda: controller.limit(limits=1, user_api="blas"))):
        t = time.perf_counter()
        for _ in range(n):
            with limit():
                pass
        costs[name] = (time.perf_counter() - t) / n * 1e6
    t = time.perf_counter()
    for _ in range(n):
        blas_threads.enter()
        blas_threads.leave()
    costs["fmu_controller.blas_threads enter/leave"] = (time.perf_counter() - t) / n * 1e6
    return costs


def run_script(build: Path, stop: float, one_thread_env: bool) -> tuple[float, float]:
    """Wall and user(+system) CPU time [s] of one run of the example script."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    if one_thread_env:
        env["OPENBLAS_NUM_THREADS"] = "1"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run([sys.executable, str(EXAMPLE), str(build / "WingRockPlant.fmu"),
                    str(build / "SDMRACController.fmu"), "--mode", "sdmrac",
                    "--stop-time", str(stop)], check=True, env=env, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, after.ru_utime - before.ru_utime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, required=True, help="FMU folder built without the limit")
    ap.add_argument("--after", type=Path, required=True, help="FMU folder built with it")
    ap.add_argument("--stop-time", type=float, default=30.0)
    ap.add_argument("--load", type=int, default=2, help="busy-looping processes (default 2)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    print("| limit, per FMI call | us |\n|---|---|")
    for name, us in limit_costs().items():
        print(f"| {name} | {us:.1f} |")
    variants = {"without the limit (default OpenBLAS threads)": (args.before, False),
                "with the limit (default OpenBLAS threads)": (args.after, False),
                "with the limit, OPENBLAS_NUM_THREADS=1 (as the CLI)": (args.after, True)}
    load = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.load)]
    try:
        times: dict[str, list[tuple[float, float]]] = {name: [] for name in variants}
        for _ in range(args.repeat):  # alternate, so drifting load hits all variants alike
            for name, (build, env) in variants.items():
                times[name].append(run_script(build, args.stop_time, env))
    finally:
        for p in load:
            p.kill()
            p.wait()
    print(f"\n{args.stop_time:g} s sdmrac through examples/fmpy_closed_loop.py, {args.load} "
          f"busy processes, median of {args.repeat}\n")
    print("| FMU | wall [s] | user CPU [s] | all wall times [s] |\n|---|---|---|---|")
    for name, runs in times.items():
        walls = [w for w, _ in runs]
        print(f"| {name} | {statistics.median(walls):.2f} | "
              f"{statistics.median(u for _, u in runs):.2f} | {' '.join(f'{w:.2f}' for w in walls)} |")


if __name__ == "__main__":
    main()
