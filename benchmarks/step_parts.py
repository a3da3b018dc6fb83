"""Where a controller step's time goes: its parts in process, the C kernel against the numpy
reference, and the step through FMI against a do-nothing FMU's.

Each path runs in a process of its own (``SDMRAC_KERNEL=numpy`` selects the reference),
alternating ``--rounds`` times; every figure is the median over the rounds of the median
over 3000 calls [us], with the ratio to the kernel path's.  In process (mode ``sdmrac``, no
training round: ``train_interval = 1000`` s, so the figures are the steps between rounds):

* ``step``: ``evaluate`` + ``advance`` of the controller core;
* ``features and law``: the ``N`` feature draws and ``u_ad``, its mean and spread;
* ``noise``: the next step's draws (the normals from the generator's words,
  :mod:`fmu_controller.normals`, then the antithetic and Ornstein-Uhlenbeck transform), the
  step's time less that of a step without it;
* ``observe``: the learner's bookkeeping (buffer, measured-target window), likewise;
* ``rest``: ``step`` minus the three (the law's update of ``W``, the reference model, checks).

Through FMI (``--fmi``, the FMUs of ``build/fmus``; :mod:`benchmarks.fmu_floor`): one step of
the do-nothing controller FMU and of the controller in modes ``baseline`` and ``sdmrac``.

    python benchmarks/step_parts.py [--rounds 3] [--fmi]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

PATHS = {"kernel": {}, "numpy": {"SDMRAC_KERNEL": "numpy"}}


def _median_us(func, n: int = 3000) -> float:
    import numpy as np

    times = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        func(i)
        times[i] = time.perf_counter() - t0
    return float(np.median(times) * 1e6)


def _core():
    import numpy as np

    from fmu_controller.config import ControllerConfig
    from fmu_controller.controller import build_controller

    core = build_controller(ControllerConfig(mode="sdmrac", train_interval=1000.0))
    xs = np.random.default_rng(0).uniform(-0.3, 0.3, (3300, 3))
    for i in range(300):  # a few points in the buffer, a full measurement window
        core.evaluate(*xs[i])
        core.advance(*xs[i], 0.01)
    return core, xs[300:]


def inprocess_parts() -> dict[str, float]:
    import numpy as np

    from fmu_controller import blas_threads

    blas_threads.enter()  # as the in-process loop computes

    def step_us(without: str | None = None) -> float:
        core, xs = _core()
        if without == "noise":
            core.basis.resample = lambda h=0.0: None
        elif without == "observe":
            core.learner.observe = lambda *args, **kwargs: None
        return _median_us(lambda i: (core.evaluate(*xs[i]), core.advance(*xs[i], 0.01)))

    parts = {"step": step_us()}
    core, xs = _core()
    f = core.basis
    if f.features_and_law(0.0, 0.0, core.W) is not None:
        parts["features and law"] = _median_us(lambda i: f.features_and_law(*xs[i, :2], core.W))
    else:
        def law(i):
            d = f.features(*xs[i, :2])
            v = d @ core.W
            m = np.add.reduce(d, axis=0) / d.shape[0]
            dev = v - float(m @ core.W)
            return float(v[0]), float(dev @ dev)
        parts["features and law"] = _median_us(law)
    parts["noise"] = parts["step"] - step_us("noise")  # the step's own calls, in its state
    parts["observe"] = parts["step"] - step_us("observe")
    parts["rest"] = parts["step"] - parts["features and law"] - parts["noise"] - parts["observe"]
    return parts


def fmi_parts() -> dict[str, float]:
    from benchmarks.fmu_floor import fmi_step_us, null_recipe
    from cosim.build import DEFAULT_BUILD_DIR, build_fmu

    from cosim.names import CHOICES

    null = build_fmu(null_recipe(), ROOT / DEFAULT_BUILD_DIR)[0]
    controller = ROOT / DEFAULT_BUILD_DIR / "SDMRACController.fmu"
    mode = CHOICES["mode"].code_of
    return {"do-nothing FMU": fmi_step_us(null),
            "baseline": fmi_step_us(controller, {"mode": mode("baseline")}),
            "sdmrac": fmi_step_us(controller, {"mode": mode("sdmrac"), "train_interval": 1000.0})}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--fmi", action="store_true", help="also the steps through FMI")
    parser.add_argument("--one", choices=("inprocess", "fmi"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(inprocess_parts() if args.one == "inprocess" else fmi_parts()))
        return
    kinds = ["inprocess"] + (["fmi"] if args.fmi else [])
    runs: dict[tuple[str, str], list[dict[str, float]]] = {}
    for _ in range(args.rounds):
        for kind in kinds:
            for path, env in PATHS.items():
                done = subprocess.run([sys.executable, __file__, "--one", kind], check=True,
                                      capture_output=True, text=True, env={**os.environ, **env})
                runs.setdefault((kind, path), []).append(json.loads(done.stdout.splitlines()[-1]))
    print(f"medians over {args.rounds} rounds [us]; load average {os.getloadavg()[0]:.1f}")
    for kind in kinds:
        print(f"\n{kind}: part | " + " | ".join(PATHS) + " | numpy / kernel")
        keys = runs[(kind, "kernel")][0]
        for key in keys:
            m = {p: statistics.median(r[key] for r in runs[(kind, p)]) for p in PATHS}
            print(f"{key} | {m['kernel']:.1f} | {m['numpy']:.1f} | {m['numpy'] / m['kernel']:.2f}x")


if __name__ == "__main__":
    main()
