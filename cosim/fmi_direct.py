"""The master's per-step FMU calls, straight to the C functions over preallocated ctypes arrays.

This is the only module that uses fmpy's private API: the FMU's C functions
in ``FMU2Slave._functions`` / ``FMU3Slave._functions`` (with the argtypes
fmpy has set) and the instance handle ``.component``.  Calling the functions
directly avoids building ctypes arrays and Python lists at every step; a
fmpy upgrade that changes these attributes touches this file only.
"""
from __future__ import annotations

import ctypes
from typing import Any, Callable

import numpy as np
from fmpy import fmi3
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2Boolean, fmi2Integer, fmi2Real, fmi2ValueReference,
                       fmi2Warning)
from fmpy.fmi3 import FMU3Slave

_FMI_TYPE = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean"}
_C_TYPE = {"Real": fmi2Real, "Integer": fmi2Integer, "Enumeration": fmi2Integer, "Boolean": fmi2Boolean}
#: FMI 3.0 types exchanged through the float64 array: C function suffix and ctypes type.
_NUMERIC3 = ("Float32", "Float64", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64")
_FMI_TYPE3 = {**{t: t for t in _NUMERIC3}, "Enumeration": "Int64", "Boolean": "Boolean"}
_C_TYPE3 = {t: getattr(fmi3, f"fmi3{f}") for t, f in _FMI_TYPE3.items()}


class Batch:
    """One fmi2Get/Set call of one type over preallocated ctypes arrays (FMI 2.0 form)."""

    PREFIX, FUNCTION_TYPE, C_TYPE = "fmi2", _FMI_TYPE, _C_TYPE

    def __init__(self, fmu: FMU2Slave | FMU3Slave, get: bool, type_: str, vrs: list[int],
                 cols: list[int]) -> None:
        self.fname = f"{self.PREFIX}{'Get' if get else 'Set'}{self.FUNCTION_TYPE[type_]}"
        self.func = fmu._functions[self.fname]
        self.component = fmu.component
        self.n = len(vrs)
        self.vr = (fmi2ValueReference * self.n)(*vrs)  # fmi3ValueReference is the same type
        self.buf = (self.C_TYPE[type_] * self.n)()
        self.view = np.ctypeslib.as_array(self.buf)
        self.cols: Any = np.asarray(cols, dtype=np.intp)
        if cols and cols == list(range(cols[0], cols[0] + self.n)):  # outputs are read into
            self.cols = slice(cols[0], cols[0] + self.n)  # consecutive columns: a slice is faster

    def get(self, values: np.ndarray) -> None:
        status = self.func(self.component, self.vr, self.n, self.buf)
        if status > fmi2Warning:
            raise FMICallException(self.fname, status)
        values[self.cols] = self.view

    def set(self, values: np.ndarray) -> None:
        self.view[:] = values[self.cols]
        status = self.func(self.component, self.vr, self.n, self.buf)
        if status > fmi2Warning:
            raise FMICallException(self.fname, status)


class Batch3(Batch):
    """The FMI 3.0 form: ``fmi3GetFloat64(instance, vr, nvr, values, nValues)`` and the like."""

    PREFIX, FUNCTION_TYPE, C_TYPE = "fmi3", _FMI_TYPE3, _C_TYPE3

    def get(self, values: np.ndarray) -> None:
        status = self.func(self.component, self.vr, self.n, self.buf, self.n)
        if status > fmi3.fmi3Warning:
            raise FMICallException(self.fname, status)
        values[self.cols] = self.view

    def set(self, values: np.ndarray) -> None:
        self.view[:] = values[self.cols]
        status = self.func(self.component, self.vr, self.n, self.buf, self.n)
        if status > fmi3.fmi3Warning:
            raise FMICallException(self.fname, status)


class Step3:
    """``fmi3DoStep`` called like ``fmi2DoStep(component, t, h, noSetPrior)``.

    ``noSetFMUStatePriorToCurrentPoint`` is always true, as the master passes for
    FMI 2.0; the output arguments are preallocated.  Event handling and early
    return are off (instantiated so), so of the outputs only
    ``terminateSimulation`` matters: the run ends with an error naming it.
    """

    def __init__(self, fmu: FMU3Slave) -> None:
        self.func = fmu._functions["fmi3DoStep"]
        self.terminate = fmi3.fmi3Boolean()
        self.outputs = (ctypes.pointer(fmi3.fmi3Boolean()), ctypes.pointer(self.terminate),
                        ctypes.pointer(fmi3.fmi3Boolean()), ctypes.pointer(fmi3.fmi3Float64()))

    def __call__(self, component, t: float, h: float, no_set_prior) -> int:
        status = self.func(component, t, h, True, *self.outputs)
        if self.terminate.value and status <= fmi3.fmi3Warning:
            raise FMICallException("fmi3DoStep (terminateSimulation requested)", status)
        return status


def exchangeable(fmi3_: bool, type_: str) -> bool:
    """Whether values of modelDescription type ``type_`` go through the float64 exchange."""
    return type_ in (_C_TYPE3 if fmi3_ else _C_TYPE)


def batch(fmu: FMU2Slave | FMU3Slave, get: bool, type_: str, vrs: list[int],
          cols: list[int]) -> Batch:
    """The get (``get``) or set call of values of ``type_`` at ``vrs``, exchanged through
    columns ``cols`` of the master's value array."""
    return (Batch3 if isinstance(fmu, FMU3Slave) else Batch)(fmu, get, type_, vrs, cols)


def stepper(fmu: FMU2Slave | FMU3Slave) -> tuple[Callable[..., int], Any]:
    """``(do_step, component)``: ``do_step(component, t, h, noSetFMUStatePriorToCurrentPoint)``
    returns the status; for FMI 2.0 the C function itself, for FMI 3.0 a :class:`Step3`."""
    if isinstance(fmu, FMU3Slave):
        return Step3(fmu), fmu.component
    return fmu._functions["fmi2DoStep"], fmu.component
