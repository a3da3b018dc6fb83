"""The floor of a controller step through FMI: the do-nothing controller FMU's step.

:data:`NULL_RECIPE` builds :mod:`benchmarks.null_controller_fmu` (the controller's variables,
the project's adapter, nothing computed).  :func:`fmi_step_us` times one controller step as
the master makes it (set the four inputs, read every Real and Integer output, ``doStep``),
straight through the FMU's C functions, for that FMU or the real controller: the real one's
time over the floor's is what the controller's own Python and numpy add to pythonfmu's cost.
It imports fmpy only (a benchmark process must not import the project's FMU packages before
the FMUs load theirs).
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Mapping

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
#: The controller's inputs, set at every step.
INPUTS = ("phi", "p", "r", "delta_a_applied")
H = 0.01


def null_recipe():
    """The :class:`cosim.build.FmuRecipe` of the do-nothing controller (FMI 2.0)."""
    from cosim.build import FmuRecipe

    return FmuRecipe("NullController", ROOT / "benchmarks" / "null_controller_fmu.py",
                     (ROOT / "fmu_common", ROOT / "fmu_controller"))


def fmi_step_us(fmu: Path, parameters: Mapping[str, str] | None = None, steps: int = 3000) -> float:
    """Median time [us] of one controller step through FMI 2.0 (module docstring) of ``fmu``,
    instantiated with the String, Integer and Real ``parameters`` (an Integer choice as its
    code), over ``steps`` steps."""
    import ctypes

    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave, fmi2Integer, fmi2Real, fmi2ValueReference

    md = read_model_description(str(fmu))
    variables = {v.name: v for v in md.modelVariables}
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu)),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="floor")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    setters = {"String": (slave.setString, str), "Integer": (slave.setInteger, int),
               "Real": (slave.setReal, float)}
    for name, value in (parameters or {}).items():
        var = variables[name]
        setter, convert = setters[var.type]
        setter([var.valueReference], [convert(value)])
    slave.enterInitializationMode()
    slave.exitInitializationMode()

    def refs(names):
        return (fmi2ValueReference * len(names))(*(variables[n].valueReference for n in names))

    reals = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    ints = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Integer"]
    f = slave._functions
    c = slave.component
    set_real, get_real, get_int, do_step = (f["fmi2SetReal"], f["fmi2GetReal"],
                                            f["fmi2GetInteger"], f["fmi2DoStep"])
    in_vr, out_vr, int_vr = refs(INPUTS), refs(reals), refs(ints)
    in_buf, out_buf, int_buf = (fmi2Real * 4)(), (fmi2Real * len(reals))(), (fmi2Integer * len(ints))()
    times = np.empty(steps)
    clock = time.perf_counter
    t = 0.0
    try:
        for k in range(steps):
            in_buf[0], in_buf[1] = 0.01 * np.sin(0.01 * k), 0.01 * np.cos(0.01 * k)
            t0 = clock()
            set_real(c, in_vr, 4, in_buf)
            get_real(c, out_vr, len(reals), out_buf)
            get_int(c, int_vr, len(ints), int_buf)
            status = do_step(c, ctypes.c_double(t), ctypes.c_double(H), 1)
            times[k] = clock() - t0
            if status > 1:
                raise RuntimeError(f"{fmu.name}: fmi2DoStep failed at t = {t:g} s")
            t += H
    finally:
        slave.terminate()
        slave.freeInstance()
    return float(np.median(times[steps // 10:]) * 1e6)
