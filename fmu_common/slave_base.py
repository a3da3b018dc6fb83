"""Thin pythonfmu base class that turns a :class:`Variable` list into an FMU.

What pythonfmu 0.7.0 leaves out and this class adds:

* units, ``min``/``max`` and ``UnitDefinitions`` in the modelDescription;
* a complete ``ModelStructure``: outputs with their direct input
  dependencies, and ``InitialUnknowns``;
* parameter checks against the declared ranges, input checks for non-finite
  values, and log helpers with FMI categories.

Error reporting follows what pythonfmu can express: a Python exception in any
callback becomes ``fmi2Fatal`` and destroys the instance, so expected problems
are logged (``logStatusError``/``logStatusWarning``) and ``do_step`` returns
``False`` (``fmi2Discard``), which leaves the instance usable.
"""
from __future__ import annotations

import math
from typing import Any, Callable
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Slave, Integer, Real, String
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability

from .state_codec import StateFormatError, decode_state, encode_state, snapshot
from .variables import UNITS, Variable

_PY_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}
_CAST: dict[str, Callable[[Any], Any]] = {"Real": float, "Integer": int, "Boolean": bool, "String": str}


class DescribedSlave(Fmi2Slave):
    """Base for the project's FMUs: declare ``VARIABLES``, implement :meth:`compute_outputs`.

    Subclasses keep parameter and input values in ``self.values`` (filled from
    the declared start values) and write their outputs to ``self.values`` in
    :meth:`compute_outputs`, which is called lazily before an output is read
    after inputs or state changed.
    """

    VARIABLES: tuple[Variable, ...] = ()

    log_categories = {
        "logStatusWarning": "Warnings: the FMU continues, results may be affected.",
        "logStatusDiscard": "A step was discarded: bad input or state; the instance is unchanged.",
        "logStatusError": "Errors: invalid parameters or a failed step.",
        "logStatusFatal": "Fatal errors.",
        "logEvents": "Informational events: training rounds, buffer changes.",
        "logAll": "All messages.",
    }

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        # Outputs read 0 until they are computed (always finite, also after a failed initialization).
        self.values: dict[str, Any] = {v.name: (0 if v.causality == "output" else v.start)
                                       for v in self.VARIABLES}
        self.spec: dict[str, Variable] = {}
        self._outputs_stale = True
        self.initialized = False
        #: Set when initialization failed; every later step is refused with it.
        self.config_error: str | None = None
        for var in self.VARIABLES:
            self._register(var)
        # Value references are the positions in VARIABLES (pythonfmu numbers them in order).
        self._name_of = [v.name for v in self.VARIABLES]
        self._type_of = [v.type for v in self.VARIABLES]
        self._inputs = [v for v in self.VARIABLES if v.causality == "input"]

    # ------------------------------------------------------------------ variables
    def _register(self, var: Variable) -> None:
        self.spec[var.name] = var
        name = var.name
        kwargs: dict[str, Any] = dict(
            causality=getattr(Fmi2Causality, var.causality),
            variability=getattr(Fmi2Variability, var.effective_variability),
            description=var.description,
        )
        if var.causality == "output":
            kwargs["initial"] = Fmi2Initial.calculated
            getter = lambda: self._read_output(name)  # noqa: E731
            setter = None
        else:
            if var.initial is not None:
                kwargs["initial"] = getattr(Fmi2Initial, var.initial)
            getter = lambda: self.values[name]  # noqa: E731
            setter = (lambda value: self._write(name, value))
        self.register_variable(_PY_TYPES[var.type](name, getter=getter, setter=setter, **kwargs))

    def _read_output(self, name: str) -> Any:
        self._refresh_outputs()
        return self.values[name]

    def _refresh_outputs(self) -> None:
        if self._outputs_stale:
            problem = self.input_problem()
            if problem is None:
                self.compute_outputs()
            else:  # keep the last valid outputs; the next doStep is refused
                self.log_discard(f"outputs held at their last valid values: {problem}")
            self._outputs_stale = False

    # Fast paths for the per-step calls: one staleness check per call instead of
    # one getter per variable (pythonfmu's generic loop dominates a step otherwise).
    def _get(self, vrs: list[int], type_: str) -> list[Any]:
        self._refresh_outputs()
        names, types, values = self._name_of, self._type_of, self.values
        out = []
        for vr in vrs:
            if types[vr] != type_:
                raise TypeError(f"variable with valueReference={vr} is not of type {type_}")
            out.append(values[names[vr]])
        return out

    def get_real(self, vrs: list[int]) -> list[float]:
        return [float(v) for v in self._get(vrs, "Real")]

    def get_integer(self, vrs: list[int]) -> list[int]:
        return [int(v) for v in self._get(vrs, "Integer")]

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        names, types = self._name_of, self._type_of
        for vr, value in zip(vrs, values):
            if types[vr] != "Real":
                raise TypeError(f"variable with valueReference={vr} is not of type Real")
            self._write(names[vr], value)

    def _write(self, name: str, value: Any) -> None:
        var = self.spec[name]
        value = _CAST[var.type](value)
        if var.causality == "input":
            self.values[name] = value
            self._outputs_stale = True
            return
        if not self.initialized:
            # Checked as a whole at exitInitializationMode, which refuses to run on a bad value.
            self.values[name] = value
            return
        if var.effective_variability != "tunable":
            self.log_error(f"{name} is a fixed parameter and cannot be changed after initialization")
            return
        problem = var.check(value)
        if problem is not None:
            self.log_error(problem + "; the previous value is kept")
            return
        self.values[name] = value
        self._outputs_stale = True
        if self.initialized:
            self.on_tunable_change(name)

    def mark_outputs_stale(self) -> None:
        """Force :meth:`compute_outputs` before the next output read."""
        self._outputs_stale = True

    # ------------------------------------------------------------------ hooks
    def compute_outputs(self) -> None:
        """Write all outputs into ``self.values`` from the current state and inputs."""

    def on_tunable_change(self, name: str) -> None:
        """Called after a tunable parameter changed during simulation."""

    def core_state(self) -> Any:
        """Everything beyond ``self.values`` that a saved FMU state must hold."""
        return None

    def restore_core_state(self, state: Any, values: dict[str, Any]) -> None:
        """Inverse of :meth:`core_state`, for parameter ``values``; raise to refuse (nothing changed)."""

    # ------------------------------------------------------------------ FMU state
    # pythonfmu calls these for fmi2Get/Set/Serialize/DeSerializeFMUstate.  They
    # must not raise (that would be fmi2Fatal): a foreign state is logged and ignored.
    def _get_fmu_state(self) -> dict[str, Any]:
        return {"values": dict(self.values), "initialized": self.initialized,
                "config_error": self.config_error, "core": snapshot(self.core_state())}

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        if not isinstance(state, dict) or "values" not in state:
            problem = state.get("invalid") if isinstance(state, dict) else None
            self.log_error(f"FMU state not restored: {problem or 'not a state of this FMU'}")
            return
        if set(state["values"]) != set(self.values):
            self.log_error("FMU state not restored: it was saved by a different FMU")
            return
        values = dict(state["values"])
        try:
            self.restore_core_state(snapshot(state["core"]), values)
        except (ValueError, KeyError, TypeError, OSError) as exc:
            self.log_error(f"FMU state not restored: {exc}")
            return
        self.values = values
        self.initialized = state["initialized"]
        self.config_error = state["config_error"]
        self.mark_outputs_stale()

    @staticmethod
    def _fmu_state_to_bytes(state: dict[str, Any]) -> bytes:
        return encode_state(state)

    @staticmethod
    def _fmu_state_from_bytes(data: bytes) -> dict[str, Any]:
        try:
            return decode_state(data)
        except StateFormatError as exc:
            return {"invalid": str(exc)}

    # ------------------------------------------------------------------ checks
    def check_parameters(self) -> str | None:
        """First parameter that violates its declared range, as a message, else ``None``."""
        for var in self.VARIABLES:
            if var.causality == "parameter":
                problem = var.check(self.values[var.name])
                if problem is not None:
                    return problem
        return None

    def input_problem(self) -> str | None:
        """A message naming the first input that is non-finite or outside its range, else ``None``."""
        values = self.values
        for var in self._inputs:
            problem = var.check(values[var.name])
            if problem is not None:
                return "input " + problem
        return None

    def check_step_size(self, step_size: float, limit: float) -> str | None:
        """A message if the communication step is not in (0, ``limit``] seconds."""
        if not math.isfinite(step_size) or step_size <= 0.0 or step_size > limit:
            return (f"communication step size {step_size!r} s is not valid; "
                    f"expected 0 < h <= {limit:g} s")
        return None

    # ------------------------------------------------------------------ logging
    def log_error(self, msg: str) -> None:
        self.log(msg, Fmi2Status.error, "logStatusError")

    def log_warning(self, msg: str) -> None:
        self.log(msg, Fmi2Status.warning, "logStatusWarning")

    def log_discard(self, msg: str) -> None:
        self.log(msg, Fmi2Status.discard, "logStatusDiscard")

    def log_event(self, msg: str) -> None:
        self.log(msg, Fmi2Status.ok, "logEvents")

    def refuse_step(self, msg: str) -> bool:
        """Log ``msg`` as a discarded step and return ``False`` (``fmi2Discard``)."""
        self.log_discard(msg)
        return False

    # ------------------------------------------------------------------ XML
    def to_xml(self, model_options: dict[str, str] = dict()) -> Element:  # noqa: B006 (pythonfmu signature)
        root = super().to_xml(model_options)
        used = sorted({v.unit for v in self.VARIABLES if v.unit})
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
            if var.type in ("Real", "Integer"):
                if var.min is not None:
                    typed.set("min", _xml_number(var.min, var.type))
                if var.max is not None:
                    typed.set("max", _xml_number(var.max, var.type))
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


def _xml_number(value: float, type_: str) -> str:
    return str(int(value)) if type_ == "Integer" else f"{value:.16g}"
