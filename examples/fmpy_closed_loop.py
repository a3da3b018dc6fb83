#!/usr/bin/env python3
"""Close the loop around the S-DMRAC controller FMU with nothing but fmpy.

A user's own script, written against the FMUs alone (it imports nothing from
the S-DMRAC project): it co-simulates the wing-rock plant FMU and the
controller FMU over the paper's experiment -- 100 s, x0 = (1 deg, 1 deg/s),
r = +1 rad on [20, 40) s and -1 rad on [60, 80) s -- and prints how well the
roll angle tracks the reference model.

Stepping order (Gauss-Seidel, controller first), at every t_k = k h:

1. set the controller's inputs phi, p (from the plant) and r(t_k);
2. read its output delta_a (it depends directly on those inputs) and set it
   as the plant's input, held over [t_k, t_k + h];
3. doStep(t_k, h) on the controller (it adapts with the inputs of t_k), then
   on the plant.

Usage::

    python examples/fmpy_closed_loop.py WingRockPlant.fmu SDMRACController.fmu \\
        [--mode mrac] [--step 0.01] [--stop-time 100] [--out loop.csv]

The numpy, scipy and torch that the controller FMU imports must be
installed in the Python that runs this script.
"""
from __future__ import annotations

import argparse
import csv
import math
import shutil
import sys

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave


def command(t: float) -> float:
    """The paper's reference command r(t) [rad]; the 1e-9 s guards t = k h against rounding."""
    t += 1e-9
    if 20.0 <= t < 40.0:
        return 1.0
    if 60.0 <= t < 80.0:
        return -1.0
    return 0.0


class Instance:
    """One FMU instance with name-based access to its Real variables."""

    def __init__(self, path: str, name: str, start: dict[str, object], start_time: float) -> None:
        md = read_model_description(path)
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.types = {v.name: v.type for v in md.modelVariables}
        self.unzipped = extract(path)
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=self.unzipped,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(loggingOn=True)  # fmpy passes a logger and memory callbacks
        self.fmu.setupExperiment(startTime=start_time)
        for var, value in start.items():
            if self.types[var] == "String":
                self.fmu.setString([self.vr[var]], [str(value)])
            else:
                self.fmu.setReal([self.vr[var]], [float(value)])
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def set(self, **values: float) -> None:
        self.fmu.setReal([self.vr[n] for n in values], list(values.values()))

    def get(self, *names: str) -> list[float]:
        return self.fmu.getReal([self.vr[n] for n in names])

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()
        shutil.rmtree(self.unzipped, ignore_errors=True)


def simulate(plant_fmu: str, controller_fmu: str, mode: str, h: float, stop: float) -> list[dict]:
    """Rows of ``t, r, phi, p, delta_a, phi_m, u_ad, Delta`` at every communication point."""
    x0 = math.radians(1.0)
    plant = Instance(plant_fmu, "plant", {"phi0": x0, "p0": x0}, 0.0)
    controller = Instance(controller_fmu, "controller", {"mode": mode}, 0.0)
    rows = []
    try:
        n = round(stop / h)
        for k in range(n + 1):
            t = k * h
            phi, p, delta = plant.get("phi", "p", "Delta")
            r = command(t)
            controller.set(phi=phi, p=p, r=r)
            delta_a, phi_m, u_ad = controller.get("delta_a", "phi_m", "u_ad")
            plant.set(delta_a=delta_a)
            rows.append(dict(t=t, r=r, phi=phi, p=p, delta_a=delta_a, phi_m=phi_m, u_ad=u_ad, Delta=delta))
            if k < n:
                controller.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
                plant.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
    finally:
        controller.close()
        plant.close()
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("plant", help="the plant FMU (WingRockPlant.fmu or your own)")
    parser.add_argument("controller", help="the controller FMU (SDMRACController.fmu)")
    parser.add_argument("--mode", default="mrac", help="controller mode: baseline, mrac, dmrac, sdmrac")
    parser.add_argument("--step", type=float, default=0.01, help="communication step [s]")
    parser.add_argument("--stop-time", type=float, default=100.0, help="horizon [s]")
    parser.add_argument("--out", help="write every row to this CSV file")
    args = parser.parse_args()
    rows = simulate(args.plant, args.controller, args.mode, args.step, args.stop_time)
    if args.out:
        with open(args.out, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(rows[0])
            writer.writerows([repr(v) for v in row.values()] for row in rows)
    rms_e = math.sqrt(sum((r["phi"] - r["phi_m"]) ** 2 for r in rows) / len(rows))
    late = [r for r in rows if r["t"] >= 50.0] or rows
    rms_d = math.sqrt(sum((r["u_ad"] - r["Delta"]) ** 2 for r in late) / len(late))
    print(f"{len(rows)} points, h = {args.step:g} s, mode {args.mode}")
    print(f"rms tracking error phi - phi_m: {rms_e:.6g} rad")
    print(f"rms estimation error u_ad - Delta (t >= 50 s): {rms_d:.6g} rad/s^2")
    print(f"final phi = {rows[-1]['phi']:.6g} rad, p = {rows[-1]['p']:.6g} rad/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
