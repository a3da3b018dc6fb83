"""Soak benchmark: one hour of simulated time with S-DMRAC through the FMUs.

Runs the closed loop (controller and plant FMUs, Gauss-Seidel, h = 0.01 s) on
a command that keeps exciting the plant (the paper scenario's 100 s pattern
repeated), records only every 100th communication point, and samples the
process's resident memory once per simulated minute.  Prints the resident
memory at the start and the end (and how much of the growth is the master's
timing arrays and record buffer, which become resident as they are written), the median controller step time in the
first and the last simulated minute, the buffer size against its budget and
the training counters.  Not a test: it prints figures.

    python benchmarks/soak.py [--hours 1.0] [--build-dir build/fmus] [--set controller.X=V ...]
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from cosim.build import DEFAULT_BUILD_DIR, build_all
from cosim.cli import parse_assignments
from cosim.master import CoSimulation
from cosim.system import CONNECTIONS
from fmu_common.scenarios import get_scenario

PAPER = get_scenario("paper")


def repeated_paper_command(t: float) -> float:
    """The paper scenario's command, repeated every 100 s."""
    return PAPER.command(t % PAPER.stop_time)


def rss_mb() -> float:
    """Current resident set size of this process [MB] (Linux /proc)."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    import resource

    return pages * resource.getpagesize() / 2 ** 20


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--step", type=float, default=0.01)
    ap.add_argument("--build-dir", type=Path, default=DEFAULT_BUILD_DIR)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args()
    values = parse_assignments(args.set)
    controller = {"mode": "sdmrac", **values["controller"]}
    fmus = build_all(args.build_dir)
    stop = round(args.hours * 3600.0, 6)
    steps_per_minute = round(60.0 / args.step)
    samples: list[tuple[float, float]] = []  # (simulated time [s], RSS [MB])

    def progress(k: int, n: int) -> None:
        if k % steps_per_minute == 0 or k == n:
            samples.append((k * args.step, rss_mb()))

    sim = CoSimulation({"controller": fmus["controller"], "plant": fmus["plant"]}, CONNECTIONS,
                       parameters={"controller": controller,
                                   "plant": {"phi0": PAPER.x0[0], "p0": PAPER.x0[1], **values["plant"]}},
                       sources={"command.r": repeated_paper_command}, order=["controller", "plant"])
    samples.append((0.0, rss_mb()))
    started = time.perf_counter()
    result = sim.run(stop, args.step, progress=progress, record_every=100)
    wall = time.perf_counter() - started
    ctrl = result.timings["doStep.controller"]
    exch = result.timings["exchange"][:-1]
    step_total = ctrl + exch + result.timings["doStep.plant"]
    first, last = step_total[:steps_per_minute], step_total[-steps_per_minute:]
    rss = np.array([m for _, m in samples])
    filled_bytes = sum(a.nbytes for a in result.timings.values()) + result.data.nbytes
    budget = controller.get("p_max", 200)
    figures = {
        "simulated_s": stop, "wall_s": wall, "real_time_factor": stop / wall,
        "rss_start_mb": float(rss[0]), "rss_after_first_minute_mb": float(rss[1]),
        "rss_end_mb": float(rss[-1]), "rss_max_mb": float(rss.max()),
        "rss_growth_after_first_10_min_mb": float(rss[-1] - rss[min(10, len(rss) - 1)]),
        # The master's per-call timing arrays and its record buffer are allocated up front and
        # become resident page by page as they are written: growth that is not a leak.
        "preallocated_filled_after_10_min_mb": filled_bytes * (1 - 10 * 60 / stop) / 2 ** 20,
        "step_median_first_minute_us": float(np.median(first) * 1e6),
        "step_median_last_minute_us": float(np.median(last) * 1e6),
        "step_p99_first_minute_us": float(np.percentile(first, 99) * 1e6),
        "step_p99_last_minute_us": float(np.percentile(last, 99) * 1e6),
        "buffer_size_max": int(result["controller.buffer_size"].max()), "buffer_budget": budget,
        "train_count": int(result["controller.train_count"][-1]),
        "train_rejected": int(result["controller.train_rejected"][-1]),
        "recorded_rows": len(result.data),
    }
    for key, value in figures.items():
        print(f"{key:36s} {value:.4g}" if isinstance(value, float) else f"{key:36s} {value}")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2) + "\n")


if __name__ == "__main__":
    main()
