"""A minimal direct fmpy driver for tests that call an FMU step by step."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

STATUS = ("ok", "warning", "discard", "error", "fatal")
_EXTRACTED: dict[str, str] = {}


def _unzipped(path: Path) -> str:
    """Each FMU is extracted once per test session (many tests instantiate it)."""
    key = str(path)
    if key not in _EXTRACTED:
        _EXTRACTED[key] = extract(key)
    return _EXTRACTED[key]


class Driven:
    """One FMU instance with name-based get/set; log messages are kept in ``messages``."""

    def __init__(self, path: Path, name: str = "instance", parameters: dict[str, Any] | None = None,
                 start_time: float = 0.0, logging_on: bool = True, categories: list[str] | None = None,
                 initialize: bool = True) -> None:
        self.md = read_model_description(str(path))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.dir = _unzipped(path)
        self.messages: list[tuple[str, str, str]] = []  # (status, category, text)
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        self.callbacks.allocateMemory = defaultCallbacks.allocateMemory
        self.callbacks.freeMemory = defaultCallbacks.freeMemory
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(loggingOn=logging_on, callbacks=self.callbacks)
        if categories is not None:
            self.fmu.setDebugLogging(True, categories)
        self.fmu.setupExperiment(startTime=start_time)
        self.set(**(parameters or {}))
        if initialize:
            self.initialize()

    def _log(self, env, instance, status, category, message) -> None:
        self.messages.append((STATUS[status], category.decode(), message.decode()))

    def initialize(self) -> None:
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

    def try_step(self, t: float, h: float) -> str:
        """``doStep`` returning the FMI status name instead of raising."""
        try:
            self.step(t, h)
        except FMICallException as exc:
            return STATUS[exc.status]
        return "ok"

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()
