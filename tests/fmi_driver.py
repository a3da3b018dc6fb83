"""A minimal direct fmpy driver for tests that need to call an FMU step by step."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave


class Driven:
    """One FMU instance with name-based get/set, for tests."""

    def __init__(self, path: Path, name: str = "instance", parameters: dict[str, Any] | None = None,
                 start_time: float = 0.0) -> None:
        self.md = read_model_description(str(path))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.dir = extract(str(path))
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(loggingOn=False)
        self.fmu.setupExperiment(startTime=start_time)
        self.set(**(parameters or {}))
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def set(self, **values: Any) -> None:
        for name, value in values.items():
            v = self.vars[name]
            if v.type == "Real":
                self.fmu.setReal([v.valueReference], [float(value)])
            elif v.type == "Integer":
                self.fmu.setInteger([v.valueReference], [int(value)])
            elif v.type == "Boolean":
                self.fmu.setBoolean([v.valueReference], [bool(value)])
            else:
                self.fmu.setString([v.valueReference], [str(value)])

    def get(self, *names: str) -> list[float]:
        return [self.fmu.getReal([self.vars[n].valueReference])[0] if self.vars[n].type == "Real"
                else self.fmu.getInteger([self.vars[n].valueReference])[0] for n in names]

    def step(self, t: float, h: float) -> None:
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()
