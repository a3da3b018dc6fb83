"""FMI 3.0 adapter: :class:`fmu_common.slave_core.SlaveCore` on pythonfmu3's ``Fmi3Slave``.

An FMI 3.0 FMU script combines it with the same behaviour class as the FMI 2.0
FMU::

    class WingRockPlant(DescribedSlave3, WingRockPlantBehaviour, Fmi3Slave):
        ...

``Fmi3Slave`` is named again at the end only because pythonfmu3 0.3.4 finds
the slave class by matching a one-line ``class NAME(...Fmi3Slave...):``
statement in the script's source; for Python it changes nothing (this
adapter already derives from it).

The variables are those of FMI 2.0, with the FMI 3.0 types (Real ->
``Float64``, Integer -> ``Int32``, Boolean, String) and the same value
references, plus the independent variable ``time`` [s] at the end (FMI 3.0
asks for one).  What pythonfmu3 0.3.4 leaves out and this class adds:

* ``min``/``max`` of Float64 and Int32 variables (units and
  ``UnitDefinitions`` are pythonfmu3's own ``unit``/``register_units``);
* a complete ``ModelStructure``: ``Output`` with the value references of its
  direct input dependencies, and ``InitialUnknown``;
* ``canHandleVariableCommunicationStepSize="true"``: pythonfmu3 writes the
  value of an unrelated option there (a leftover loop variable);
* the model's ``author``, ``description`` and ``DefaultExperiment``, which
  ``Fmi3SlaveBase.__init__`` resets on the instance.

``time`` is the FMU's communication point (:attr:`SlaveCore.time`): the start
time, then ``t_k + h`` after an accepted ``doStep(t_k, h)``, saved and
restored with the FMU state.  pythonfmu3 0.3.4 drops the start time of
``fmi3EnterInitializationMode`` (it never calls ``setup_experiment``); the
native loader passes it on as a set of the reserved value reference
:data:`fmu_common.host_protocol.START_TIME_VR` right after that call.

Every ``fmi3Get*``/``fmi3Set*`` call of a type the FMU has takes the core's
checked fast path; the loader refuses the other types itself.  The FMI state
machine and the host's clock are :class:`fmu_common.host_protocol.HostProtocol`'s.
"""
from __future__ import annotations

from typing import Any
from xml.etree.ElementTree import Element, SubElement

from pythonfmu3 import Boolean, Fmi3Slave, Float64, Int32, String, Unit
from pythonfmu3.enums import Fmi3Causality, Fmi3Initial, Fmi3Status, Fmi3Variability

from .host_protocol import HostProtocol
from .slave_core import Getter, Setter, SlaveCore, range_attributes, start_attribute
from .variables import UNITS, Variable

_PY_TYPES = {"Real": Float64, "Integer": Int32, "Boolean": Boolean, "String": String}


class DescribedSlave3(HostProtocol, SlaveCore, Fmi3Slave):
    """FMI 3.0 slave of a behaviour class (see :mod:`fmu_common.slave_core`)."""

    STATUS = Fmi3Status
    FMI = "fmi3"
    FMU_STATE = "FMUState"
    TYPE_NAMES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
    START_TIME_BY_REFERENCE = True

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        cls = type(self)
        self.author, self.description = cls.author, cls.description
        self.default_experiment = cls.default_experiment
        units = sorted({*self.used_units(), "s"})  # "s" for time
        self.register_units([Unit(name, **UNITS[name]) for name in units])
        time = Float64("time", causality=Fmi3Causality.independent,
                       variability=Fmi3Variability.continuous, unit="s",
                       description="Simulation time: the communication point the FMU has reached",
                       getter=lambda: self.time)
        self.register_variable(time)
        self._time_vr = time.value_reference

    def _declare(self, var: Variable, initial: str | None, getter: Getter, setter: Setter | None) -> None:
        kwargs: dict[str, Any] = dict(
            causality=Fmi3Causality[var.causality],
            variability=Fmi3Variability[var.effective_variability],
            description=var.description,
        )
        if initial is not None:
            kwargs["initial"] = Fmi3Initial[initial]
        if var.unit:
            kwargs["unit"] = var.unit
        self.register_variable(_PY_TYPES[var.type](var.name, getter=getter, setter=setter, **kwargs))

    def other_reference(self, vr: int) -> tuple[str, str] | None:
        return ("time, the independent variable", "Float64") if vr == self._time_vr else None

    # ------------------------------------------------------------------ values
    def get_float64(self, vrs: list[int]) -> list[float]:
        if self._time_vr in vrs:  # ``time`` is not in self.values
            others = [vr for vr in vrs if vr != self._time_vr]
            values = iter(self._get(others, "Real", "fmi3GetFloat64"))
            return [self.time if vr == self._time_vr else next(values) for vr in vrs]
        return self._get(vrs, "Real", "fmi3GetFloat64")  # floats: converted by PyFloat_AsDouble

    def get_int32(self, vrs: list[int]) -> list[int]:
        return [int(v) for v in self._get(vrs, "Integer", "fmi3GetInt32")]

    def get_boolean(self, vrs: list[int]) -> list[bool]:
        return self._get(vrs, "Boolean", "fmi3GetBoolean")

    def get_string(self, vrs: list[int]) -> list[str]:
        return self._get(vrs, "String", "fmi3GetString")

    def set_float64(self, vrs: list[int], values: list[float]) -> None:
        self._set(vrs, values, "Real", "fmi3SetFloat64")

    def set_int32(self, vrs: list[int], values: list[int]) -> None:
        self._set(vrs, values, "Integer", "fmi3SetInt32")

    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        self._set(vrs, values, "Boolean", "fmi3SetBoolean")

    def set_string(self, vrs: list[int], values: list[str]) -> None:
        self._set(vrs, values, "String", "fmi3SetString")

    # ------------------------------------------------------------------ XML
    def to_xml(self, model_options: dict[str, str] = dict()) -> Element:  # noqa: B006 (pythonfmu3 signature)
        root = super().to_xml(model_options)
        root.find("CoSimulation").set("canHandleVariableCommunicationStepSize", str(
            model_options.get("canHandleVariableCommunicationStepSize", True)).lower())
        vr_of = {}
        for element in root.find("ModelVariables"):
            var = self.spec.get(element.get("name"))
            if var is None:  # the independent variable
                continue
            vr_of[var.name] = element.get("valueReference")
            for key, value in range_attributes(var).items():
                element.set(key, value)
            if element.get("start") is not None and start_attribute(var) is not None:
                element.set("start", start_attribute(var))  # pythonfmu3 writes 15 digits
        structure = root.find("ModelStructure")
        for child in list(structure):
            structure.remove(child)
        outputs = [v for v in self.VARIABLES if v.causality == "output"]
        for v in outputs:
            SubElement(structure, "Output", valueReference=vr_of[v.name],
                       dependencies=" ".join(vr_of[d] for d in v.depends_on))
        for v in outputs:
            SubElement(structure, "InitialUnknown", valueReference=vr_of[v.name])
        return root
