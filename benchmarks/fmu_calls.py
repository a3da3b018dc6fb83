"""What each FMI call of a plant or command step costs, against a do-nothing FMU's.

One step as the master makes it (:mod:`cosim.master`): set the inputs (the plant's
``delta_a``; the command has none), read every Real output, ``doStep``, each call timed on
its own, straight through the FMU's C functions (as :mod:`benchmarks.fmu_floor` times the
controller).  The plant is driven in closed loop by a stabilising law computed from the
outputs it returned, ``delta_a = -Delta - 4 phi - 4 p + 0.5 sin(0.7 t)`` (outside the timed
calls), so its state crosses ``phi = 0`` and ``p = 0`` as in a real run.  Cases:

* ``plant``: the paper's plant (every realistic condition off);
* ``plant+conditions``: position limit 3, rate limit 50, delay 0.02 s, sensor noise on;
* ``command``: the paper's scenario;
* ``null plant`` / ``null command``: do-nothing FMUs with the same variables and the
  project's adapter (:mod:`benchmarks.null_plant_fmu`, :mod:`benchmarks.null_command_fmu`),
  built from this tree: the floor that pythonfmu, ctypes and the adapter set.

Each case of each FMU folder runs in a process of its own, the folders alternating
``--rounds`` times; every figure is the median over the rounds of the median over
``--steps`` steps [us].

    python benchmarks/fmu_calls.py [--rounds 5] [--steps 3000] [--fmus DIR ...]
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
H = 0.01
CALLS = ("set", "get", "doStep", "step")

CASES = {
    "plant": ("WingRockPlant.fmu", {}),
    "plant+conditions": ("WingRockPlant.fmu", {
        "delta_a_limit": 3.0, "delta_a_rate_limit": 50.0, "delta_a_delay": 0.02,
        "sensor_noise_phi": 0.001, "sensor_noise_p": 0.002, "seed": 7}),
    "command": ("ScenarioCommand.fmu", {}),
}
NULL_SCRIPTS = {"null plant": ("NullPlant", "null_plant_fmu.py", "fmu_plant"),
                "null command": ("NullCommand", "null_command_fmu.py", "fmu_command")}


def null_fmu(case: str) -> Path:
    """The do-nothing FMU of ``case`` ("null plant", "null command"), built into this tree's
    build folder if it is not up to date."""
    sys.path.insert(0, str(ROOT))
    from cosim.build import DEFAULT_BUILD_DIR, FmuRecipe, build_fmu

    name, script, package = NULL_SCRIPTS[case]
    recipe = FmuRecipe(name, ROOT / "benchmarks" / script, (ROOT / "fmu_common", ROOT / package))
    return build_fmu(recipe, ROOT / DEFAULT_BUILD_DIR)[0]


def call_us(fmu: Path, parameters: dict, steps: int) -> dict[str, float]:
    """Median time [us] of each call of one step (module docstring) of ``fmu`` with the Real
    and Integer ``parameters``, over ``steps`` steps (the first tenth left out)."""
    import ctypes

    import numpy as np
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave, fmi2Integer, fmi2Real, fmi2ValueReference

    md = read_model_description(str(fmu))
    variables = {v.name: v for v in md.modelVariables}
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu)),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="calls")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    for name, value in parameters.items():
        var = variables[name]
        if var.type == "Integer":
            slave.setInteger([var.valueReference], [int(value)])
        else:
            slave.setReal([var.valueReference], [float(value)])
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    reals = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    f, c = slave._functions, slave.component
    set_real, get_real, do_step = f["fmi2SetReal"], f["fmi2GetReal"], f["fmi2DoStep"]
    in_vr = (fmi2ValueReference * len(inputs))(*(variables[n].valueReference for n in inputs))
    out_vr = (fmi2ValueReference * len(reals))(*(variables[n].valueReference for n in reals))
    in_buf, out_buf = (fmi2Real * max(1, len(inputs)))(), (fmi2Real * len(reals))()
    at = {n: i for i, n in enumerate(reals)}
    closed_loop = inputs == ["delta_a"]
    times = np.empty((steps, 4))
    clock = time.perf_counter
    t = 0.0
    try:
        for k in range(steps):
            if closed_loop:  # from the last outputs read (0 before the first read)
                in_buf[0] = (-out_buf[at["Delta"]] - 4.0 * out_buf[at["phi"]] - 4.0 * out_buf[at["p"]]
                             + 0.5 * np.sin(0.7 * t))
            t0 = clock()
            if inputs:
                set_real(c, in_vr, len(inputs), in_buf)
            t1 = clock()
            get_real(c, out_vr, len(reals), out_buf)
            t2 = clock()
            status = do_step(c, ctypes.c_double(t), ctypes.c_double(H), 1)
            t3 = clock()
            times[k] = (t1 - t0, t2 - t1, t3 - t2, t3 - t0)
            if status > 1:
                raise RuntimeError(f"{fmu.name}: fmi2DoStep failed at t = {t:g} s")
            t += H
    finally:
        slave.terminate()
        slave.freeInstance()
    medians = np.median(times[steps // 10:], axis=0) * 1e6
    return dict(zip(CALLS, map(float, medians)))


def _one(case: str, fmu: str, steps: int) -> dict[str, float]:
    parameters = CASES[case][1] if case in CASES else {}
    return call_us(Path(fmu), parameters, steps)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--fmus", nargs="+", default=[str(ROOT / "build" / "fmus")],
                        help="folders of built FMUs, timed alternately (default build/fmus)")
    parser.add_argument("--one", nargs=2, metavar=("CASE", "FMU"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(_one(*args.one, args.steps)))
        return
    runs: list[tuple[str, str]] = [(case, str(Path(d) / CASES[case][0])) for case in CASES
                                   for d in args.fmus]
    runs += [(case, str(null_fmu(case))) for case in NULL_SCRIPTS]
    results: dict[tuple[str, str], list[dict[str, float]]] = {}
    for _ in range(args.rounds):
        for case, fmu in runs:
            done = subprocess.run([sys.executable, __file__, "--one", case, fmu, "--steps",
                                   str(args.steps)], check=True, capture_output=True, text=True)
            results.setdefault((case, fmu), []).append(json.loads(done.stdout.splitlines()[-1]))
    print(f"medians over {args.rounds} rounds of the median over {args.steps} steps [us]")
    print("| case | FMU folder | " + " | ".join(CALLS) + " |")
    print("|---|---|" + "---|" * len(CALLS))
    for case, fmu in runs:
        m = [statistics.median(r[call] for r in results[(case, fmu)]) for call in CALLS]
        folder = str(Path(fmu).parent) if case in CASES else "(this tree)"
        print(f"| {case} | {folder} | " + " | ".join(f"{v:.2f}" for v in m) + " |")


if __name__ == "__main__":
    main()
