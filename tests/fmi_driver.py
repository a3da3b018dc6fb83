"""A minimal direct fmpy driver for tests that call an FMU step by step (FMI 2.0 or 3.0)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi3 import FMU3Slave

from cosim.names import fmu_values
from cosim.native_loader import loader_unavailable

STATUS = ("ok", "warning", "discard", "error", "fatal")
#: What a call returns during which the FMU refused something (logged an error): Error through
#: the native loader (cosim/native/fmu_loader.c), OK from pythonfmu's own binary where there is none.
INIT_ERROR = REFUSED = "error" if loader_unavailable() is None else "ok"
_EXTRACTED: dict[str, str] = {}
#: fmpy's get/set method suffix by modelDescription type.
_SUFFIX = {"Real": "Real", "Integer": "Integer", "Float64": "Float64", "Int32": "Int32",
           "Boolean": "Boolean", "String": "String"}
_CAST = {"Real": float, "Float64": float, "Integer": int, "Int32": int, "Boolean": bool, "String": str}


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
        self.start_time = start_time
        self.fmi3 = self.md.fmiVersion == "3.0"
        ident = self.md.coSimulation.modelIdentifier
        if self.fmi3:
            self.fmu = FMU3Slave(guid=self.md.guid, unzipDirectory=self.dir, modelIdentifier=ident,
                                 instanceName=name)
            self.fmu.instantiate(loggingOn=logging_on, logMessage=self._log3)
        else:
            self.callbacks = fmi2CallbackFunctions()
            self.callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
            self.callbacks.allocateMemory = defaultCallbacks.allocateMemory
            self.callbacks.freeMemory = defaultCallbacks.freeMemory
            self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir, modelIdentifier=ident,
                                 instanceName=name)
            self.fmu.instantiate(loggingOn=logging_on, callbacks=self.callbacks)
        if categories is not None:
            self.fmu.setDebugLogging(True, categories)
        if not self.fmi3:
            self.fmu.setupExperiment(startTime=start_time)
        self.set(**(parameters or {}))
        if initialize:
            self.initialize()

    def _log(self, env, instance, status, category, message) -> None:
        self.messages.append((STATUS[status], category.decode(), message.decode()))

    def _log3(self, env, status, category, message) -> None:  # FMI 3.0: no instance name
        self._log(env, None, status, category, message)

    def initialize(self) -> None:
        """Enter and leave initialization mode; ``init_status`` is the status of the leaving
        ("error" when the FMU refused a parameter: it then refuses every step too)."""
        if self.fmi3:
            self.fmu.enterInitializationMode(startTime=self.start_time)
        else:
            self.fmu.enterInitializationMode()
        try:
            self.fmu.exitInitializationMode()
            self.init_status = "ok"
        except FMICallException as exc:
            self.init_status = STATUS[exc.status]

    def set(self, **values: Any) -> None:
        """Set by name; a choice may be given by name (set as the FMU's code)."""
        for name, value in fmu_values(values, {n: v.type for n, v in self.vars.items()}).items():
            v = self.vars[name]
            getattr(self.fmu, f"set{_SUFFIX[v.type]}")([v.valueReference], [_CAST[v.type](value)])

    def try_set(self, **values: Any) -> str:
        """``set`` returning the FMI status name instead of raising."""
        return self.status_of(self.set, **values)

    @staticmethod
    def status_of(call, *args, **kwargs) -> str:
        """The FMI status name of an fmpy call (``"ok"`` unless it raised)."""
        try:
            call(*args, **kwargs)
        except FMICallException as exc:
            return STATUS[exc.status]
        return "ok"

    def get(self, *names: str) -> list[Any]:
        return [getattr(self.fmu, f"get{_SUFFIX[self.vars[n].type]}")([self.vars[n].valueReference])[0]
                for n in names]

    def step(self, t: float, h: float) -> None:
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    def try_step(self, t: float, h: float) -> str:
        """``doStep`` returning the FMI status name instead of raising."""
        try:
            self.step(t, h)
        except FMICallException as exc:
            return STATUS[exc.status]
        return "ok"

    # FMU state, in either version's spelling.
    def get_state(self):
        return self.fmu.getFMUState() if self.fmi3 else self.fmu.getFMUstate()

    def set_state(self, state) -> None:
        if self.fmi3:
            self.fmu.setFMUState(state)
        else:
            self.fmu.setFMUstate(state)

    def serialize(self, state) -> bytes:
        return self.fmu.serializeFMUState(state) if self.fmi3 else self.fmu.serializeFMUstate(state)

    def deserialize(self, blob: bytes):
        return self.fmu.deserializeFMUState(blob) if self.fmi3 else self.fmu.deSerializeFMUstate(blob)

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()
