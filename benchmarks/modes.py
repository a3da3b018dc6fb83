"""One co-simulation of the paper scenario per controller mode: accuracy and wall time.

Runs every mode (and the RBF basis of MRAC) through the FMUs and the master,
Gauss-Seidel, h = 0.01 s, seed 0, one after the other in this process, and
prints a Markdown table of the per-run metrics of
:mod:`cosim.experiments.metrics` (RMS tracking error, RMS estimation error
and weight variation over the second half, training rounds) with the wall
time of each run.

    python benchmarks/modes.py [--build-dir build/fmus] [--step 0.01]
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from cosim.build import DEFAULT_BUILD_DIR, build_all
from cosim.experiments.compare import CONTENDERS
from cosim.experiments.metrics import run_metrics
from cosim.system import closed_loop
from fmu_common.scenarios import get_scenario
from fmu_controller.modes import DEEP_MODES, mode_label

#: Every contender of the comparison (each mode, each fixed basis), and the last deep mode again
#: with the asynchronous trainer.
RUNS = {c.label: {"mode": c.mode, **dict(c.fixed)} for c in CONTENDERS.values()}
RUNS[f"{mode_label(DEEP_MODES[-1])}, async trainer"] = {"mode": DEEP_MODES[-1], "trainer": "async"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--build-dir", type=Path, default=DEFAULT_BUILD_DIR)
    ap.add_argument("--step", type=float, default=0.01)
    args = ap.parse_args()
    fmus = build_all(args.build_dir)
    scenario = get_scenario("paper")
    print("| run | RMS e_phi [rad] | RMS u_ad - Delta, 2nd half [rad/s^2] | "
          "TV(W), 2nd half | trainings | wall time [s] |")
    print("|---|---|---|---|---|---|")
    for label, params in RUNS.items():
        started = time.perf_counter()
        result = closed_loop(fmus, scenario, params).run(scenario.stop_time, args.step)
        wall = time.perf_counter() - started
        m = run_metrics(result.data)
        print(f"| {label} | {m['rms_e_phi']:.4f} | {m['rms_uad_error_2nd_half']:.4f} | "
              f"{m['tv_W_2nd_half']:.2f} | {m['trainings']:.0f} | {wall:.2f} |", flush=True)


if __name__ == "__main__":
    main()
