"""What one FMI call costs through the FMUs' binary, for two or more builds side by side.

For every build folder given (for example the FMUs of ``main`` and of a branch), the
command FMU and the controller FMU (mode ``mrac``) are loaded with fmpy in this process and
the per-step calls of a master are timed, straight through the C functions (ctypes, as
``cosim/fmi_direct.py`` calls them):

* ``command.getReal``: ``r``, one value (the cheapest call there is);
* ``command.doStep``: one communication step of 0.01 s;
* ``controller.setReal``: ``phi, p, r``;
* ``controller.getReal``: every Real output;
* ``controller.doStep``: one communication step of 0.01 s.

The builds take turns, ``--rounds`` times, each turn in a fresh process (an FMU's Python
modules are imported once per process, so two builds cannot share one), ``--calls`` calls of
each kind per turn; the figure is the median over the rounds of the mean time per call [us],
and the ratio of every build to the first.

    python benchmarks/fmi_call_cost.py BUILD_DIR [BUILD_DIR ...] [--fmi 2|3] [--rounds 15]
"""
from __future__ import annotations

import argparse
import ctypes
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi2 import FMU2Slave, fmi2Real, fmi2ValueReference  # noqa: E402
from fmpy.fmi3 import FMU3Slave, fmi3Boolean, fmi3Float64  # noqa: E402

H = 0.01
NAMES = {"command": "ScenarioCommand", "controller": "SDMRACController"}


class Loaded:
    """One initialised instance and its per-step calls as zero-argument closures."""

    def __init__(self, build: Path, role: str, fmi: int, parameters: dict[str, str]) -> None:
        path = build / (NAMES[role] + ("-fmi3" if fmi == 3 else "") + ".fmu")
        md = read_model_description(str(path))
        self.fmi3 = fmi == 3
        cls = FMU3Slave if self.fmi3 else FMU2Slave
        self.fmu = cls(guid=md.guid, unzipDirectory=extract(str(path)),
                       modelIdentifier=md.coSimulation.modelIdentifier, instanceName=role)
        self.fmu.instantiate()
        self.vars = {v.name: v for v in md.modelVariables}
        if not self.fmi3:
            self.fmu.setupExperiment(startTime=0.0)
        for name, value in parameters.items():
            self.fmu.setString([self.vars[name].valueReference], [value])
        if self.fmi3:
            self.fmu.enterInitializationMode(startTime=0.0)
        else:
            self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.t = 0.0
        prefix = "fmi3" if self.fmi3 else "fmi2"
        self.get_f = self.fmu._functions[f"{prefix}Get{'Float64' if self.fmi3 else 'Real'}"]
        self.set_f = self.fmu._functions[f"{prefix}Set{'Float64' if self.fmi3 else 'Real'}"]
        self.step_f = self.fmu._functions[f"{prefix}DoStep"]
        self.component = self.fmu.component
        self.step_out = tuple(ctypes.pointer(t()) for t in (fmi3Boolean, fmi3Boolean, fmi3Boolean,
                                                            fmi3Float64)) if self.fmi3 else ()

    def reals(self, names: list[str]):
        vrs = (fmi2ValueReference * len(names))(*(self.vars[n].valueReference for n in names))
        return vrs, (fmi2Real * len(names))(), len(names)

    def getter(self, names: list[str]):
        vrs, buf, n = self.reals(names)
        f, c = self.get_f, self.component
        return (lambda: f(c, vrs, n, buf, n)) if self.fmi3 else (lambda: f(c, vrs, n, buf))

    def setter(self, names: list[str]):
        vrs, buf, n = self.reals(names)
        f, c = self.set_f, self.component
        return (lambda: f(c, vrs, n, buf, n)) if self.fmi3 else (lambda: f(c, vrs, n, buf))

    def stepper(self):
        f, c, out = self.step_f, self.component, self.step_out

        def step() -> int:
            status = f(c, self.t, H, True, *out) if self.fmi3 else f(c, self.t, H, True)
            self.t += H
            return status
        return step


def calls(build: Path, fmi: int) -> dict[str, object]:
    command = Loaded(build, "command", fmi, {"scenario": "paper"})
    controller = Loaded(build, "controller", fmi, {"mode": "mrac"})
    outputs = [v.name for v in controller.vars.values()
               if v.causality == "output" and v.type in ("Real", "Float64")]
    return {"command.getReal": command.getter(["r"]), "command.doStep": command.stepper(),
            "controller.setReal": controller.setter(["phi", "p", "r"]),
            "controller.getReal": controller.getter(outputs),
            "controller.doStep": controller.stepper()}


def measure(build: Path, fmi: int, n: int) -> dict[str, float]:
    """Mean time per call [us] of each kind, ``n`` calls each, in this process."""
    means = {}
    for kind, call in calls(build, fmi).items():
        start = time.perf_counter()
        for _ in range(n):
            if call() > 1:
                raise SystemExit(f"{build}: {kind} failed")
        means[kind] = (time.perf_counter() - start) / n * 1e6
    return means


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("builds", nargs="+", type=Path, help="folders of built FMUs")
    parser.add_argument("--fmi", type=int, choices=(2, 3), default=2)
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--calls", type=int, default=2000)
    parser.add_argument("--one", action="store_true", help=argparse.SUPPRESS)  # a turn's process
    args = parser.parse_args()
    if args.one:
        print(json.dumps(measure(args.builds[0], args.fmi, args.calls)))
        return
    times: list[dict[str, list[float]]] = [{} for _ in args.builds]
    for _ in range(args.rounds):
        for i, build in enumerate(args.builds):
            done = subprocess.run([sys.executable, __file__, str(build), "--fmi", str(args.fmi),
                                   "--calls", str(args.calls), "--one"],
                                  capture_output=True, text=True, check=True)
            for kind, us in json.loads(done.stdout.splitlines()[-1]).items():
                times[i].setdefault(kind, []).append(us)
    print(f"FMI {args.fmi}.0, median over {args.rounds} rounds of {args.calls} calls [us per call]")
    print("call".ljust(22) + "".join(str(b)[-28:].rjust(30) for b in args.builds))
    for kind in times[0]:
        medians = [statistics.median(t[kind]) for t in times]
        row = "".join(f"{m:12.2f} ({m / medians[0]:5.3f}x)".rjust(30) for m in medians)
        print(kind.ljust(22) + row)


if __name__ == "__main__":
    main()
