"""One timed run of the closed loop through FMI, in a process of its own (``sdmrac bench``).

    python -m benchmarks.bench_loop SPEC.json RESULT.json

``SPEC.json`` names the FMUs, the connections, the parameters and the
stepping order, the scenario whose command the master feeds as a source (as
``sdmrac run`` does), the horizon and step size, and the network for the
floors (written by :mod:`benchmarks.bench`).  FMUs built from another revision
must run the code they bundle, but a package the host has already imported
is used instead (:mod:`fmu_common.provenance`); the master imports
``fmu_common.errors``, so this module forgets the project's FMU packages
again once the master is loaded (:func:`forget_fmu_packages`), before the
FMUs are instantiated, and two revisions are timed by the same master.  The
scenarios module has no imports of the project and is loaded from its file
under a name of its own.

Per step (medians and 99th percentiles over the steps without training, in
microseconds): the ``exchange`` (every get/set call of the master), the
controller step through FMI (its inputs set, ``doStep``, its outputs read:
``exchange.controller + doStep.controller``; the outputs are evaluated
lazily when first read), the plant step likewise.  A step "with training"
is one after which ``train_count`` rose (with the asynchronous trainer the
step of the swap-in).  After the run the floors of :mod:`benchmarks.bench_floor` and
the step of the do-nothing controller FMU (:mod:`benchmarks.fmu_floor`) are measured in the
same process.
"""
from __future__ import annotations

import importlib.util
import json
import resource
import sys
from pathlib import Path
from typing import Any

import numpy as np

from cosim.master import CoSimulation

from .bench_floor import measure_floors
from .fmu_floor import fmi_step_us


def stats_us(seconds: np.ndarray) -> dict[str, float]:
    """Count, median and 99th percentile [us] and total [s] of per-step times [s]."""
    if seconds.size == 0:
        return {"n": 0, "median_us": float("nan"), "p99_us": float("nan"), "total_s": 0.0}
    return {"n": int(seconds.size), "median_us": float(np.median(seconds) * 1e6),
            "p99_us": float(np.percentile(seconds, 99) * 1e6), "total_s": float(seconds.sum())}


#: The packages that the FMUs bundle (see cosim.build).
FMU_PACKAGES = ("fmu_common", "fmu_controller", "fmu_plant", "fmu_command")


def forget_fmu_packages() -> list[str]:
    """Drop the project's FMU packages from ``sys.modules`` (the modules already imported keep
    the objects they hold), so that each FMU imports the copy it bundles; returns their names."""
    names = [m for m in sys.modules if m.split(".")[0] in FMU_PACKAGES]
    for name in names:
        del sys.modules[name]
    return names


def _scenario(name: str):
    path = Path(__file__).resolve().parent.parent / "fmu_common" / "scenarios.py"
    module_spec = importlib.util.spec_from_file_location("cosim._bench_scenarios", path)
    module = importlib.util.module_from_spec(module_spec)
    sys.modules[module_spec.name] = module  # dataclasses look their module up
    module_spec.loader.exec_module(module)
    return module.get_scenario(name)


def run(spec: dict[str, Any]) -> dict[str, Any]:
    """The run of ``spec`` (module docstring) and the floors, as plain data."""
    sources = {"command.r": _scenario(spec["scenario"]).command}
    forget_fmu_packages()
    sim = CoSimulation({k: Path(v) for k, v in spec["fmus"].items()},
                       connections=[tuple(c) for c in spec["connections"]],
                       parameters=spec["parameters"], sources=sources, order=spec["order"])
    result = sim.run(spec["stop_time"], spec["step_size"])
    t = result.timings
    n = len(t["doStep.controller"])
    count = result["controller.train_count"]
    trained = np.diff(count) > 0
    quiet = ~trained
    ctrl = t["exchange.controller"][:n] + t["doStep.controller"]
    plant = t["exchange.plant"][:n] + t["doStep.plant"]
    e_phi = result["controller.e_phi"]
    net = spec["network"]
    report = {
        "wall_s": result.metadata["wall_time_s"], "sim_s": spec["stop_time"] - 0.0,
        "exchange": stats_us(t["exchange"][:n][quiet]),
        "controller": stats_us(ctrl[quiet]),
        "controller_doStep": stats_us(t["doStep.controller"][quiet]),
        "plant": stats_us(plant[quiet]),
        "training": stats_us(t["doStep.controller"][trained]),
        "train_rounds": int(count[-1]),
        "buffer_at_rounds": [int(b) for b in result["controller.buffer_size"][1:][trained]],
        "rms_e_phi": float(np.sqrt(np.mean(e_phi ** 2))),
        # FMUs that ran another copy of their packages than the one they bundle (must be 0)
        "foreign_package_warnings": sum("already imported in this process" in r.message
                                        for r in result.log),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "children_peak_rss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0,
    }
    forget_fmu_packages()  # the do-nothing FMU imports the copies it bundles
    report["null_fmu_us"] = fmi_step_us(Path(spec["null_fmu"])) if spec.get("null_fmu") else None
    if net is not None:
        forget_fmu_packages()  # the kernel floor imports this tree's kernel
        report["floors"] = measure_floors(net, report["buffer_at_rounds"])
    return report


def main(argv: list[str] | None = None) -> None:
    spec_path, result_path = argv if argv is not None else sys.argv[1:]
    spec = json.loads(Path(spec_path).read_text())
    Path(result_path).write_text(json.dumps(run(spec)))


if __name__ == "__main__":
    main()
