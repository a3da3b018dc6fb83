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
  built from this tree: the floor that pythonfmu, ctypes and the adapter set (timed beside
  the case's FMUs).

Each case runs in a process of its own, ``--rounds`` times: the FMUs of every folder and
the do-nothing one instantiated side by side and stepped in turn (so that a change in the
machine's speed affects them alike); every figure is the median over the rounds of the
median over ``--steps`` steps [us].

    python benchmarks/fmu_calls.py [--rounds 5] [--steps 3000] [--fmus DIR ...]
"""
from __future__ import annotations

import argparse
import ctypes
import json
import math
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


class _Stepper:
    """One instance of ``fmu`` with the Real and Integer ``parameters``, stepped call by call."""

    def __init__(self, fmu: Path, parameters: dict, steps: int, name: str) -> None:
        import numpy as np
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave, fmi2Real, fmi2ValueReference

        md = read_model_description(str(fmu))
        variables = {v.name: v for v in md.modelVariables}
        slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu)),
                          modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        slave.instantiate()
        slave.setupExperiment(startTime=0.0)
        for key, value in parameters.items():
            var = variables[key]
            if var.type == "Integer":
                slave.setInteger([var.valueReference], [int(value)])
            else:
                slave.setReal([var.valueReference], [float(value)])
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        self.slave, self.fmu = slave, fmu
        self.inputs = [v.name for v in md.modelVariables if v.causality == "input"]
        reals = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
        f, self.c = slave._functions, slave.component
        self.set_real, self.get_real, self.do_step = f["fmi2SetReal"], f["fmi2GetReal"], f["fmi2DoStep"]
        self.in_vr = (fmi2ValueReference * len(self.inputs))(*(variables[n].valueReference
                                                                for n in self.inputs))
        self.out_vr = (fmi2ValueReference * len(reals))(*(variables[n].valueReference for n in reals))
        self.in_buf, self.out_buf = (fmi2Real * max(1, len(self.inputs)))(), (fmi2Real * len(reals))()
        self.n_in, self.n_out = len(self.inputs), len(reals)
        self.at = {n: i for i, n in enumerate(reals)}
        self.closed_loop = self.inputs == ["delta_a"]
        self.times = np.empty((steps, 4))

    def step(self, k: int, t: float) -> None:
        out, c = self.out_buf, self.c
        if self.closed_loop:  # from the last outputs read (0 before the first read)
            at = self.at
            self.in_buf[0] = (-out[at["Delta"]] - 4.0 * out[at["phi"]] - 4.0 * out[at["p"]]
                              + 0.5 * math.sin(0.7 * t))
        clock = time.perf_counter
        t0 = clock()
        if self.n_in:
            self.set_real(c, self.in_vr, self.n_in, self.in_buf)
        t1 = clock()
        self.get_real(c, self.out_vr, self.n_out, out)
        t2 = clock()
        status = self.do_step(c, ctypes.c_double(t), ctypes.c_double(H), 1)
        t3 = clock()
        self.times[k] = (t1 - t0, t2 - t1, t3 - t2, t3 - t0)
        if status > 1:
            raise RuntimeError(f"{self.fmu.name}: fmi2DoStep failed at t = {t:g} s")

    def medians(self) -> dict[str, float]:
        import numpy as np

        self.slave.terminate()
        self.slave.freeInstance()
        steps = len(self.times)
        return dict(zip(CALLS, map(float, np.median(self.times[steps // 10:], axis=0) * 1e6)))


def call_us(fmus: list[Path], parameters: dict, steps: int) -> list[dict[str, float]]:
    """Median time [us] of each call of one step (module docstring) of each of ``fmus``, with
    the Real and Integer ``parameters``, over ``steps`` steps (the first tenth left out); the
    FMUs are instantiated in this process and stepped in turn, so that a change in the
    machine's speed affects them alike."""
    steppers = [_Stepper(fmu, parameters, steps, f"calls{i}") for i, fmu in enumerate(fmus)]
    for k in range(steps):
        for stepper in steppers:
            stepper.step(k, k * H)
    return [stepper.medians() for stepper in steppers]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--fmus", nargs="+", default=[str(ROOT / "build" / "fmus")],
                        help="folders of built FMUs, timed in turn (default build/fmus)")
    parser.add_argument("--one", nargs="+", metavar="CASE FMU", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        case, *fmus = args.one
        print(json.dumps(call_us([Path(f) for f in fmus], CASES.get(case, ({}, {}))[1], args.steps)))
        return
    nulls = {"plant": str(null_fmu("null plant")), "command": str(null_fmu("null command"))}
    groups = {case: [str(Path(d) / fmu) for d in args.fmus] + [nulls[case.split("+")[0]]]
              for case, (fmu, _) in CASES.items()}
    results: dict[tuple[str, int], list[dict[str, float]]] = {}
    for _ in range(args.rounds):
        for case, fmus in groups.items():
            done = subprocess.run([sys.executable, __file__, "--one", case, *fmus, "--steps",
                                   str(args.steps)], check=True, capture_output=True, text=True)
            for i, r in enumerate(json.loads(done.stdout.splitlines()[-1])):
                results.setdefault((case, i), []).append(r)
    print(f"medians over {args.rounds} rounds of the median over {args.steps} steps [us]; the "
          f"FMUs of a case stepped in turn in one process")
    print("| case | FMU | " + " | ".join(CALLS) + " |")
    print("|---|---|" + "---|" * len(CALLS))
    for case, fmus in groups.items():
        for i, fmu in enumerate(fmus):
            m = [statistics.median(r[call] for r in results[(case, i)]) for call in CALLS]
            label = "do-nothing (this tree)" if i == len(fmus) - 1 else str(Path(fmu).parent)
            print(f"| {case} | {label} | " + " | ".join(f"{v:.2f}" for v in m) + " |")


if __name__ == "__main__":
    main()
