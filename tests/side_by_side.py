"""Closed loops of FMUs of several builds in one Python process, with fmpy only.

    python tests/side_by_side.py SPEC.json

``SPEC.json``: ``{"first": [folders], "imports": [modules], "loops": [{"controller": FMU,
"plant": FMU}, ...], "steps": N, "together": bool}``.  Each folder of ``first`` is put first
on ``sys.path`` and each module of ``imports`` imported before any FMU is loaded (a host
that already runs some version of the project's packages).  Each loop is a Gauss-Seidel
loop at h = 0.01 s with ``r = 0.2`` rad and every parameter at its default; with
``together`` every loop's FMUs are instantiated at once and stepped in lockstep, otherwise
one loop after the other, each freed (and with ``"delete": true`` its extracted folders
deleted) before the next.  Prints one JSON line: ``{"loops": [{"phi": [...], "delta_a":
[...]}, ...], "sys_path_grew": bool, "new_modules": [top-level names imported]}``.
This module imports nothing of the project, so a spec without ``first`` runs each
FMU's own code only.
"""
from __future__ import annotations

import importlib
import json
import shutil
import sys

H = 0.01
R = 0.2


class _Instance:
    def __init__(self, path: str, name: str) -> None:
        import fmpy
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave

        md = fmpy.read_model_description(path)
        self.fmi3 = md.fmiVersion == "3.0"
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        cls = FMU3Slave if self.fmi3 else FMU2Slave
        self.folder = fmpy.extract(path)
        self.fmu = cls(guid=md.guid, unzipDirectory=self.folder, instanceName=name,
                       modelIdentifier=md.coSimulation.modelIdentifier)
        self.fmu.instantiate()
        if not self.fmi3:
            self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def set(self, **values: float) -> None:
        setter = self.fmu.setFloat64 if self.fmi3 else self.fmu.setReal
        setter([self.vr[n] for n in values], list(values.values()))

    def get(self, *names: str) -> list[float]:
        getter = self.fmu.getFloat64 if self.fmi3 else self.fmu.getReal
        return list(getter([self.vr[n] for n in names]))

    def step(self, t: float) -> None:
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=H)

    def free(self, delete: bool) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()
        if delete:
            shutil.rmtree(self.folder)


class _Loop:
    def __init__(self, loop: dict[str, str], name: str) -> None:
        self.controller = _Instance(loop["controller"], f"{name}.controller")
        self.plant = _Instance(loop["plant"], f"{name}.plant")
        self.phi: list[float] = []
        self.delta_a: list[float] = []

    def step(self, k: int) -> None:
        phi, p = self.plant.get("phi", "p")
        self.controller.set(phi=phi, p=p, r=R)
        (delta_a,) = self.controller.get("delta_a")
        self.controller.step(k * H)
        self.plant.set(delta_a=delta_a)
        self.plant.step(k * H)
        self.phi.append(phi)
        self.delta_a.append(delta_a)

    def free(self, delete: bool = False) -> dict[str, list[float]]:
        self.controller.free(delete)
        self.plant.free(delete)
        return {"phi": self.phi, "delta_a": self.delta_a}


def run(spec: dict) -> dict:
    for folder in reversed(spec.get("first", [])):
        sys.path.insert(0, folder)
    for module in spec.get("imports", []):
        importlib.import_module(module)
    path_before = list(sys.path)
    modules_before = {m.partition(".")[0] for m in sys.modules}
    results = []
    if spec.get("together"):
        loops = [_Loop(loop, f"loop{i}") for i, loop in enumerate(spec["loops"])]
        for k in range(spec["steps"]):
            for loop in loops:
                loop.step(k)
        results = [loop.free() for loop in loops]
    else:
        for i, loop_spec in enumerate(spec["loops"]):
            loop = _Loop(loop_spec, f"loop{i}")
            for k in range(spec["steps"]):
                loop.step(k)
            results.append(loop.free(spec.get("delete", False)))
    new = {m.partition(".")[0] for m in sys.modules} - modules_before
    return {"loops": results, "sys_path_grew": sys.path != path_before, "new_modules": sorted(new)}


if __name__ == "__main__":
    with open(sys.argv[1]) as f:
        print(json.dumps(run(json.load(f))))
