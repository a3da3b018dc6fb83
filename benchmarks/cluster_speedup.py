"""Speed-up of the Dask executor: the same runs on a 1-worker and a 2-worker LocalCluster.

    python benchmarks/cluster_speedup.py [--mode sdmrac] [--runs 4] [--stop-time 30]
                                         [--workers 1 2] [--build-dir build/fmus]

For each worker count: the cluster is started (``start``, not part of the
timing), every worker imports the project's run code once (warm-up), then the runs (seeds
0..runs-1, each into a fresh store, so nothing is skipped) are timed from
submission to the last stored result (``wall``).  ``sum of runs`` is the
sum of the runs' own wall times: if it grows with the worker count, the
workers slow each other down (shared cores, memory bandwidth, other load).
``speed-up = wall(first count) / wall``.
"""
from __future__ import annotations

import argparse
import importlib
import io
import os
import tempfile
import time
from pathlib import Path

from cosim.build import DEFAULT_BUILD_DIR, RECIPES, build_fmu
from cosim.experiments.execute import execute, local_cluster
from cosim.experiments.spec import make_spec
from cosim.experiments.store import RunStore
from cosim.progress import RunsProgress


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mode", default="sdmrac")
    parser.add_argument("--runs", type=int, default=4, help="number of runs (seeds 0..runs-1)")
    parser.add_argument("--stop-time", type=float, default=30.0, help="horizon of each run [s]")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--build-dir", type=Path, default=DEFAULT_BUILD_DIR)
    args = parser.parse_args()

    fmus = {role: build_fmu(RECIPES[role], args.build_dir)[0] for role in ("plant", "controller")}
    specs = [make_spec(args.mode, seed, stop_time=args.stop_time) for seed in range(args.runs)]
    print(f"{args.runs} runs of {args.mode} (scenario paper, {args.stop_time:g} s, h = 0.01 s); "
          f"{os.cpu_count()} CPUs; load average {os.getloadavg()[0]:.2f} before")
    print(f"{'workers':>7} {'start [s]':>10} {'wall [s]':>9} {'sum of runs [s]':>16} {'speed-up':>9}")
    first = None
    for n in args.workers:
        started = time.perf_counter()
        with local_cluster(n) as cluster, tempfile.TemporaryDirectory() as tmp:
            from distributed import Client

            with Client(cluster) as client:
                client.run(importlib.import_module, "cosim.experiments.run")  # warm-up
            start = time.perf_counter() - started
            store = RunStore(tmp)
            report = execute(specs, store, fmus, scheduler=cluster.scheduler_address,
                             progress=lambda total: RunsProgress(total, stream=io.StringIO()))
            wall = report.elapsed_s
            per_run = sum(store.entry(s)["wall_time_s"] for s in specs)
            failed = len(report.failed)
        first = wall if first is None else first
        note = f"  ({failed} failed)" if failed else ""
        print(f"{n:>7} {start:>10.1f} {wall:>9.1f} {per_run:>16.1f} {first / wall:>9.2f}{note}")
    print(f"load average {os.getloadavg()[0]:.2f} after")


if __name__ == "__main__":
    main()
