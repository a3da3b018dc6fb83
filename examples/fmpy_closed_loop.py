#!/usr/bin/env python3
"""Close the loop around the S-DMRAC controller FMU with nothing but fmpy.

A user's own script, written against the FMUs alone (it imports nothing from
the S-DMRAC project): it co-simulates the wing-rock plant FMU and the
controller FMU over the paper's experiment -- 100 s, x0 = (1 deg, 1 deg/s),
r = +1 rad on [20, 40) s and -1 rad on [60, 80) s -- and prints how well the
roll angle tracks the reference model.

Stepping order (Gauss-Seidel, controller first), at every t_k = k h:

1. set the controller's inputs phi, p and delta_a_applied (from the plant;
   the last is the actuator's output, used by ``--set hedging=measured``)
   and r(t_k);
2. read its output delta_a (it depends directly on those inputs) and set it
   as the plant's input, held over [t_k, t_k + h];
3. doStep(t_k, h) on the controller (it adapts with the inputs of t_k), then
   on the plant.

Usage::

    python examples/fmpy_closed_loop.py WingRockPlant.fmu SDMRACController.fmu \\
        [--mode mrac] [--step 0.01] [--stop-time 100] [--out loop.csv] \\
        [--set seed=3 --set trainer=async --set plant.W0=2 ...]

``--set NAME=VALUE`` sets a controller parameter (``plant.NAME=VALUE`` one of
the plant), converted to the type the modelDescription declares (Real,
Integer, Boolean or String); an unknown name or a value of the wrong type
stops the script with a one-line message and exit code 2.  A choice (``mode``,
``basis``, ``hedging``, ...) is an Integer whose description lists its codes
(``Codes: 0 = baseline, 1 = mrac, ...``): it takes the name or the code.

The controller FMU imports numpy and scipy (and threadpoolctl, to keep its
BLAS to one thread) from the Python that runs this script; torch is needed
only to load or save a trained network (``weights_file``,
``save_weights_file``).
"""
from __future__ import annotations

import argparse
import csv
import difflib
import math
import os
import re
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
    """One FMU instance with name-based access to its variables."""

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
            setter = getattr(self.fmu, SETTERS[self.types[var]])
            setter([self.vr[var]], [value])
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def set(self, **values: float) -> None:
        self.fmu.setReal([self.vr[n] for n in values], list(values.values()))

    def get(self, *names: str) -> list[float]:
        return self.fmu.getReal([self.vr[n] for n in names])

    def close(self) -> None:
        """Terminate and free the instance; free it even if terminate fails."""
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()
            shutil.rmtree(self.unzipped, ignore_errors=True)


#: fmpy's setter per modelDescription type.
SETTERS = {"Real": "setReal", "Integer": "setInteger", "Boolean": "setBoolean", "String": "setString"}


def _boolean(text: str) -> bool:
    if text.lower() in ("1", "true"):
        return True
    if text.lower() in ("0", "false"):
        return False
    raise ValueError(f"{text!r} is not true/false/1/0")


#: How a command-line value becomes a value of each modelDescription type.
PARSERS = {"Real": float, "Integer": int, "Boolean": _boolean, "String": str}


def choice_codes(description: str | None) -> dict[str, int]:
    """``{name: code}`` of a choice parameter, from the ``Codes: 0 = a, 1 = b`` that ends its
    description; ``{}`` for another parameter."""
    found = re.search(r"Codes: ((?:\d+ = \w+(?:, |$))+)$", description or "")
    if not found:
        return {}
    return {name: int(code) for code, name in (pair.split(" = ") for pair in found[1].split(", "))}


def parse_value(var, text: str) -> object:
    """``text`` as a value of parameter ``var``: a choice takes a name (as its code) only, so
    that a mistyped name is not read as a number."""
    codes = choice_codes(var.description)
    if codes and text in codes:
        return codes[text]
    if codes:
        raise ValueError(f"{var.name} = {text!r} is not valid; expected one of {', '.join(codes)}")
    try:
        return PARSERS[var.type](text)
    except ValueError:
        raise ValueError(f"{var.name} is {var.type}, {text!r} is not a valid value") from None


def parse_settings(settings: list[str], fmus: dict[str, str]) -> dict[str, dict[str, object]]:
    """``--set [plant.]NAME=VALUE`` strings as ``{"controller": {...}, "plant": {...}}``, each
    value converted to its parameter's declared type; ``ValueError`` names a bad one."""
    params = {role: {v.name: v for v in read_model_description(path).modelVariables
                     if v.causality == "parameter"} for role, path in fmus.items()}
    out: dict[str, dict[str, object]] = {role: {} for role in fmus}
    for item in settings:
        name, sep, text = item.partition("=")
        if not sep:
            raise ValueError(f"--set {item!r}: expected NAME=VALUE")
        role, _, short = name.rpartition(".")
        role = role or "controller"
        if role not in params:
            raise ValueError(f"--set {item!r}: prefix {role!r} is not 'plant' (controller "
                             f"parameters take no prefix)")
        var = params[role].get(short)
        if var is None:
            close = difflib.get_close_matches(short, params[role], n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(f"--set {item!r}: the {role} has no parameter {short!r}{hint}")
        try:
            out[role][short] = parse_value(var, text)
        except ValueError as exc:
            raise ValueError(f"--set {item!r}: {exc}") from None
    return out


def simulate(plant_fmu: str, controller_fmu: str, controller_params: dict[str, object],
             plant_params: dict[str, object], h: float, stop: float) -> list[dict]:
    """Rows of ``t, r, phi, p, delta_a, phi_m, u_ad, Delta`` at every communication point."""
    x0 = math.radians(1.0)
    plant = Instance(plant_fmu, "plant", {"phi0": x0, "p0": x0, **plant_params}, 0.0)
    try:
        controller = Instance(controller_fmu, "controller", controller_params, 0.0)
    except BaseException:
        plant.close()
        raise
    rows = []
    try:
        n = round(stop / h)
        for k in range(n + 1):
            t = k * h
            phi, p, delta, applied = plant.get("phi", "p", "Delta", "delta_a_applied")
            r = command(t)
            controller.set(phi=phi, p=p, r=r, delta_a_applied=applied)  # applied: for hedging
            delta_a, phi_m, u_ad = controller.get("delta_a", "phi_m", "u_ad")
            plant.set(delta_a=delta_a)
            rows.append(dict(t=t, r=r, phi=phi, p=p, delta_a=delta_a, phi_m=phi_m, u_ad=u_ad, Delta=delta))
            if k < n:
                controller.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
                plant.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
    finally:
        try:
            controller.close()
        finally:
            plant.close()
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("plant", help="the plant FMU (WingRockPlant.fmu or your own)")
    parser.add_argument("controller", help="the controller FMU (SDMRACController.fmu)")
    parser.add_argument("--mode", default="mrac", help="controller mode (default mrac; the controller FMU's mode parameter describes them all)")
    parser.add_argument("--step", type=float, default=0.01, help="communication step [s]")
    parser.add_argument("--stop-time", type=float, default=100.0, help="horizon [s]")
    parser.add_argument("--out", help="write every row to this CSV file")
    parser.add_argument("--set", action="append", default=[], metavar="[plant.]NAME=VALUE",
                        help="a controller (or plant.) parameter, typed from the modelDescription "
                             "(repeatable)")
    args = parser.parse_args()
    for path in (args.plant, args.controller):
        if not os.path.isfile(path):
            print(f"error: no such FMU: {path}", file=sys.stderr)
            return 2
    try:
        params = parse_settings([f"mode={args.mode}", *args.set],
                                {"controller": args.controller, "plant": args.plant})
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    rows = simulate(args.plant, args.controller, params["controller"], params["plant"],
                    args.step, args.stop_time)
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
