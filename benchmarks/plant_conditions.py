"""The plant FMU's realistic conditions on the paper scenario: what they cost and what they do.

One co-simulation per condition (MRAC, oracle basis, Gauss-Seidel, h = 0.01 s),
printing a Markdown table of the plant's doStep wall time (median and 99th
percentile over the run, from the master's timings), the RMS tracking error
on the true state and on the measurement, and the control chatter (RMS
step-to-step change of the command ``delta_a``).

    python benchmarks/plant_conditions.py [--build-dir build/fmus] [--mode mrac]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from cosim.build import DEFAULT_BUILD_DIR, build_all
from cosim.system import closed_loop
from fmu_common.scenarios import get_scenario

NOISE = {"sensor_noise_phi": 0.01, "sensor_noise_p": 0.05, "seed": 1}
LIMITS = {"delta_a_limit": 5.0, "delta_a_rate_limit": 50.0}
RUNS = {
    "defaults (paper plant)": {},
    "noise 0.01 rad, 0.05 rad/s": NOISE,
    "limit 5 rad/s^2, rate 50 rad/s^3": LIMITS,
    "delay 0.02 s (2 steps)": {"delta_a_delay": 0.02},
    "delay 0.025 s (2.5 steps)": {"delta_a_delay": 0.025},
    "all of the above, delay 0.025 s": {**NOISE, **LIMITS, "delta_a_delay": 0.025},
}


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--build-dir", type=Path, default=DEFAULT_BUILD_DIR)
    ap.add_argument("--mode", default="mrac")
    args = ap.parse_args()
    fmus = build_all(args.build_dir)
    scenario = get_scenario("paper")
    print("| plant conditions | plant doStep median / p99 [us] | RMS e_phi, true [rad] | "
          "RMS e_phi, measured [rad] | chatter [rad/s^2] |")
    print("|---|---|---|---|---|")
    for label, plant in RUNS.items():
        result = closed_loop(fmus, scenario, {"mode": args.mode}, plant).run(scenario.stop_time, 0.01)
        d = result.data
        step_us = 1e6 * result.timings["doStep.plant"]
        true_err = d["plant.phi_true"] - d["controller.phi_m"]
        print(f"| {label} | {np.median(step_us):.1f} / {np.percentile(step_us, 99):.1f} | "
              f"{rms(true_err):.4f} | {rms(d['controller.e_phi']):.4f} | "
              f"{rms(np.diff(d['controller.delta_a'])):.4f} |", flush=True)


if __name__ == "__main__":
    main()
