"""FMI 2.0 adapter: :class:`fmu_common.slave_core.SlaveCore` on pythonfmu's ``Fmi2Slave``.

An FMI 2.0 FMU script combines it with a behaviour class::

    class WingRockPlant(DescribedSlave, WingRockPlantBehaviour):
        ...

What pythonfmu 0.7.0 leaves out and this class adds to the modelDescription:

* units, ``min``/``max`` and ``UnitDefinitions``;
* a complete ``ModelStructure``: outputs with their direct input
  dependencies, and ``InitialUnknowns``.

Every ``fmi2Get*``/``fmi2Set*`` call takes the core's checked fast path
(:meth:`SlaveCore._get`, :meth:`SlaveCore._set`); the FMI state machine and
the host's clock are :class:`fmu_common.host_protocol.HostProtocol`'s.  Every FMI 2.0 script ends with
``keep_namespace(globals())`` (see :func:`keep_namespace`).
"""
from __future__ import annotations

from typing import Any
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Slave, Integer, Real, String
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability

from .host_protocol import HostProtocol
from .slave_core import Getter, Setter, SlaveCore, range_attributes, start_attribute
from .variables import UNITS, Variable

_PY_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}

#: The FMU scripts' module namespaces, once per execution of a script (see :func:`keep_namespace`).
_NAMESPACES: list[dict[str, Any]] = []


def keep_namespace(namespace: dict[str, Any]) -> None:
    """Take one reference to an FMU script's module namespace; the script's last statement.

    pythonfmu 0.7.0's ``fmi2Instantiate`` finds the slave class by executing the
    script's source again in the module's namespace, and then releases one
    reference to that namespace which it never took (``Py_DECREF`` of the
    borrowed ``PyModule_GetDict`` in ``findClass``).  A script whose class
    defines methods happens to leak one reference per method at each
    execution, which hides the bug; a script that only combines an adapter
    with a behaviour class would have its namespace freed at the first
    instantiation (a crash at the next access).  Calling this at the end of
    the script takes the reference that pythonfmu releases, once per
    execution.
    """
    _NAMESPACES.append(namespace)


class DescribedSlave(HostProtocol, SlaveCore, Fmi2Slave):
    """FMI 2.0 slave of a behaviour class (see :mod:`fmu_common.slave_core`)."""

    STATUS = Fmi2Status
    FMI = "fmi2"
    FMU_STATE = "FMUstate"
    TYPE_NAMES = {"Real": "Real", "Integer": "Integer", "Boolean": "Boolean", "String": "String"}

    def _declare(self, var: Variable, initial: str | None, getter: Getter, setter: Setter | None) -> None:
        kwargs: dict[str, Any] = dict(
            causality=getattr(Fmi2Causality, var.causality),
            variability=getattr(Fmi2Variability, var.effective_variability),
            description=var.description,
        )
        if initial is not None:
            kwargs["initial"] = getattr(Fmi2Initial, initial)
        self.register_variable(_PY_TYPES[var.type](var.name, getter=getter, setter=setter, **kwargs))

    def get_real(self, vrs: list[int]) -> list[float]:
        # Real values are stored as floats; pythonfmu converts with PyFloat_AsDouble.
        return self._get(vrs, "Real", "fmi2GetReal")

    def get_integer(self, vrs: list[int]) -> list[int]:
        return [int(v) for v in self._get(vrs, "Integer", "fmi2GetInteger")]

    def get_boolean(self, vrs: list[int]) -> list[bool]:
        return self._get(vrs, "Boolean", "fmi2GetBoolean")

    def get_string(self, vrs: list[int]) -> list[str]:
        return self._get(vrs, "String", "fmi2GetString")

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        self._set(vrs, values, "Real", "fmi2SetReal")

    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        self._set(vrs, values, "Integer", "fmi2SetInteger")

    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        self._set(vrs, values, "Boolean", "fmi2SetBoolean")

    def set_string(self, vrs: list[int], values: list[str]) -> None:
        self._set(vrs, values, "String", "fmi2SetString")

    def to_xml(self, model_options: dict[str, str] = dict()) -> Element:  # noqa: B006 (pythonfmu signature)
        root = super().to_xml(model_options)
        used = self.used_units()
        if used:
            units = Element("UnitDefinitions")
            for name in used:
                SubElement(SubElement(units, "Unit", name=name), "BaseUnit",
                           {k: str(e) for k, e in UNITS[name].items()})
            # FMI 2.0 schema order: CoSimulation, UnitDefinitions, TypeDefinitions, ...
            root.insert(list(root).index(root.find("CoSimulation")) + 1, units)
        index = {}
        for i, sv in enumerate(root.find("ModelVariables"), start=1):
            var = self.spec[sv.get("name")]
            index[var.name] = i
            typed = sv[0]
            if var.unit:
                typed.set("unit", var.unit)
            for key, value in range_attributes(var).items():
                typed.set(key, value)
            if typed.get("start") is not None and start_attribute(var) is not None:
                typed.set("start", start_attribute(var))  # pythonfmu writes 15 digits
        structure = root.find("ModelStructure")
        for child in list(structure):
            structure.remove(child)
        outputs = [v for v in self.VARIABLES if v.causality == "output"]
        if outputs:
            out = SubElement(structure, "Outputs")
            init = SubElement(structure, "InitialUnknowns")
            for v in outputs:
                deps = " ".join(str(index[d]) for d in v.depends_on)
                SubElement(out, "Unknown", index=str(index[v.name]), dependencies=deps)
                SubElement(init, "Unknown", index=str(index[v.name]))
        return root
