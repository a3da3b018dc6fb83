"""The FMI-version-independent part of the project's FMU slaves (imports no pythonfmu).

Every FMU is written once, as a *behaviour* class on :class:`SlaveCore`
(``fmu_plant/plant_behaviour.py``, ...), and combined with one thin adapter
per FMI version into the class a builder packages:

* FMI 2.0: :class:`fmu_common.fmi2_adapter.DescribedSlave` on ``pythonfmu.Fmi2Slave``;
* FMI 3.0: :class:`fmu_common.fmi3_adapter.DescribedSlave3` on ``pythonfmu3.Fmi3Slave``.

The adapter comes first in the bases (``class WingRockPlant(DescribedSlave3,
WingRockPlantBehaviour, ...)``), so it can wrap the behaviour's hooks; the
method resolution order is then adapter, behaviour, :class:`SlaveCore`,
pythonfmu base.

What lives here, for both versions:

* the :class:`Variable` list, ``self.values`` (parameters and inputs from
  their start values, outputs computed lazily by :meth:`compute_outputs`
  before the first read after an input or the state changed);
* parameter checks against the declared ranges, input checks for
  non-finite or out-of-range values;
* log helpers with FMI categories (the status enumeration is the adapter's
  :attr:`STATUS`; FMI 2 and FMI 3 number the statuses alike);
* the FMU state (``values`` plus the behaviour's :meth:`core_state`),
  serialised with the safe codec of :mod:`fmu_common.state_codec`;
* what the adapters add to the modelDescription in both versions: the used
  units (:meth:`SlaveCore.used_units`), ``min``/``max``
  (:func:`range_attributes`) and round-trip Real starts
  (:func:`start_attribute`); each adapter writes its version's
  ``ModelStructure`` from ``Variable.depends_on``.

Error reporting: a Python exception in any callback would become ``Fatal``
in pythonfmu and destroy the instance (and crash the host at its next call),
so no callback raises.  A refused call logs an error (``logStatusError``) and
returns normally: the native loader (``cosim/native/fmu_loader.c``) makes the
call's status Error; a refused step logs a discard and ``do_step`` returns
``False`` (Discard).  Either way the instance is unchanged and usable.  A
value reference that is unknown or of another type is refused in every
get and set with a message naming the reference, the function and the type;
so is setting an output, a fixed parameter after initialisation, a tunable
one out of its range, a value of the wrong type, or anything after terminate.
A set is all or nothing: the whole call is checked before any value of it is
applied.  An FMU state from outside (``fmi*DeSerializeFMUstate``) is checked
field by field before it is accepted (:mod:`fmu_common.state_schema`; the
behaviour's ``core`` by :meth:`SlaveCore.core_problem`).  The FMI state machine
and the host's clock are :mod:`fmu_common.host_protocol`'s.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from operator import itemgetter
from enum import IntEnum
from typing import Any, Callable, ClassVar

from .host_protocol import INITIALIZATION, INSTANTIATED, PHASES, SIMULATING, START_TIME_VR, TERMINATED
from .provenance import attach
from .state_codec import StateFormatError, decode_state, encode_state, snapshot
from .state_schema import boolean, finite, integer, none, optional, real, text
from .variables import Variable

#: Marker of an input check that has to be redone.
_UNCHECKED = object()

#: What :func:`_checked_value` returns for a value of the wrong type.
_REFUSED = object()
#: What a refused get returns for each value asked for (the status says it is not a value).
_PLACEHOLDER: dict[str, Any] = {"Real": 0.0, "Integer": 0, "Boolean": False, "String": ""}
#: pythonfmu passes value references as C ints: 2^31 and above arrive negative.
_U32 = 0xFFFFFFFF
#: What a variable's value in an FMU state from outside must be, by type.
_VALUE_SCHEMA = {"Real": real, "Integer": integer(-2**31, 2**31 - 1), "Boolean": boolean, "String": text}
#: Distinct value-reference lists remembered as checked (a master asks for the same ones).
_CHECKED_LISTS = 4096



def _checked_value(value: Any, type_: str) -> Any:
    """``value`` as a value of the FMI type ``type_`` ("Real", "Integer", "Boolean" or
    "String"), or :data:`_REFUSED` if it is not one."""
    if type_ == "Real":
        ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
        return float(value) if ok else _REFUSED
    if type_ == "Integer":
        ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
        return int(value) if ok else _REFUSED
    if type_ == "Boolean":
        return bool(value) if isinstance(value, numbers.Integral) else _REFUSED
    return value if isinstance(value, str) else _REFUSED


def _reader(names: list[str]) -> Callable[[dict[str, Any]], list[Any]]:
    """``values -> [values[n] for n in names]``, as one C call (the per-step read)."""
    if len(names) > 1:
        many = itemgetter(*names)
        return lambda values: list(many(values))
    return lambda values: [values[n] for n in names]


Getter = Callable[[], Any]
Setter = Callable[[Any], None]


@dataclass(frozen=True)
class DefaultExperiment:
    """The modelDescription's DefaultExperiment; both pythonfmu versions read these attributes."""

    start_time: float | None = None
    stop_time: float | None = None
    step_size: float | None = None
    tolerance: float | None = None


class SlaveCore:
    """Base of the behaviour classes: declare ``VARIABLES``, implement :meth:`compute_outputs`.

    Behaviours keep parameter and input values in ``self.values`` (filled
    from the declared start values) and write their outputs to
    ``self.values`` in :meth:`compute_outputs`.  An adapter supplies
    :attr:`STATUS` and :meth:`_declare` (the pythonfmu variable of a
    :class:`Variable`); pythonfmu supplies ``log``.
    """

    VARIABLES: ClassVar[tuple[Variable, ...]] = ()
    #: The adapter's FMI status enumeration (``Fmi2Status`` or ``Fmi3Status``).
    STATUS: ClassVar[type[IntEnum]]
    #: The adapter's prefix of FMI function names ("fmi2", "fmi3") and its names of the types.
    FMI: ClassVar[str]
    FMU_STATE: ClassVar[str]  # "FMUstate" (FMI 2.0) or "FMUState" (FMI 3.0), as in the function names
    TYPE_NAMES: ClassVar[dict[str, str]]
    #: Whether the start time arrives as a set of ``START_TIME_VR`` (FMI 3.0, from the loader).
    START_TIME_BY_REFERENCE: ClassVar[bool] = False
    #: modelDescription attributes, set by the behaviour as class attributes.
    author: str | None = None
    description: str | None = None
    default_experiment: DefaultExperiment | None = None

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
        self.values: dict[str, Any] = {v.name: (_PLACEHOLDER[v.type] if v.causality == "output"
                                                else v.start) for v in self.VARIABLES}
        self.spec: dict[str, Variable] = {}
        self._outputs_stale = True
        self.initialized = False
        #: Set when initialization failed; every later step is refused with it.
        self.config_error: str | None = None
        #: Where the FMU is in FMI's state machine (see :mod:`fmu_common.host_protocol`).
        self.phase = INSTANTIATED
        #: The host's start time and the FMU's current communication point [s].
        self.start_time = 0.0
        self.time = 0.0
        for var in self.VARIABLES:
            self._register(var)
        # Value references are the positions in VARIABLES (pythonfmu numbers them in order).
        self._name_of = [v.name for v in self.VARIABLES]
        self._type_of = [v.type for v in self.VARIABLES]
        self._inputs = [v for v in self.VARIABLES if v.causality == "input"]
        #: ``values -> [values of the names]`` of the value-reference lists read before.
        self._readers: dict[tuple, Callable[[dict[str, Any]], list[Any]]] = {}
        #: ``(names, whether all are Real inputs)`` of the value-reference lists set before.
        self._set_plans: dict[tuple, tuple[list[str], bool]] = {}
        self._input_check: str | None | object = _UNCHECKED  # cached input_problem()
        attach(kwargs.get("resources"))  # this build's own code, sys.path as it was

    # ------------------------------------------------------------------ variables
    def _register(self, var: Variable) -> None:
        self.spec[var.name] = var
        name = var.name
        if var.causality == "output":
            self._declare(var, "calculated", lambda: self._read_output(name), None)
        else:
            self._declare(var, var.initial, lambda: self.values[name],
                          lambda value: self._write(name, value, f"setting {name}"))

    def _declare(self, var: Variable, initial: str | None, getter: Getter, setter: Setter | None) -> None:
        """Register ``var`` with pythonfmu (adapter); ``initial`` is its FMI ``initial`` or ``None``."""
        raise NotImplementedError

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

    # Fast paths for the per-step get/set calls of the adapters: one staleness check per
    # call instead of one getter per variable (pythonfmu's generic loop dominates a step otherwise).
    # ``function`` (e.g. "fmi2GetReal") is only used in a refusal's message.
    def _get(self, vrs: list[int], type_: str, function: str) -> list[Any]:
        key = (type_, *vrs)
        read = self._readers.get(key)  # a master asks for the same references
        if read is None:
            if len(vrs) == 1 and vrs[0] & _U32 == START_TIME_VR and type_ in ("Real", "Float64"):
                return [self.time]  # the loader's question (a host's is refused by the loader)
            names = self._checked_names(vrs, type_, function)
            if names is None:
                return [_PLACEHOLDER[type_]] * len(vrs)
            if len(self._readers) >= _CHECKED_LISTS:
                self._readers.clear()
            read = self._readers[key] = _reader(names)
        if self._outputs_stale:
            try:
                self._refresh_outputs()
            except Exception as exc:  # noqa: BLE001 (an exception would be Fatal and crash the host)
                self.log_error(f"{function} failed: {type(exc).__name__}: {exc}")
                return [_PLACEHOLDER[type_]] * len(vrs)
        return read(self.values)

    def _set(self, vrs: list[int], values: list[Any], type_: str, function: str) -> bool:
        """Set ``vrs`` to ``values`` as ``function`` does, all or nothing: the whole call is
        checked (references, types, causalities, fixed parameters, tunable ranges, the types
        of the values) before any of it is applied.  Whether it was applied."""
        key = (type_, *vrs)
        plan = self._set_plans.get(key)
        if plan is None:
            if (self.START_TIME_BY_REFERENCE and type_ == "Real" and len(vrs) == 1
                    and vrs[0] & _U32 == START_TIME_VR):
                return self._start_time_from_loader(values[0], function)
            names = self._checked_names(vrs, type_, function)
            if names is None:
                return False
            if len(self._set_plans) >= _CHECKED_LISTS:
                self._set_plans.clear()
            spec = self.spec
            plan = self._set_plans[key] = (names, type_ == "Real" and all(
                spec[n].causality == "input" for n in names))
        if self.phase == TERMINATED:
            self.log_error(f"{function} refused: the FMU is terminated (values are set before "
                           f"{self.FMI}Terminate)")
            return False
        names, real_inputs = plan
        if real_inputs:  # the per-step path: floats from the C interface, stored as they are
            for value in values:
                if type(value) is not float:
                    return self._write_checked(names, values, function)
            stored = self.values
            for name, value in zip(names, values):
                stored[name] = value
            self._outputs_stale = True
            self._input_check = _UNCHECKED
            return True
        return self._write_checked(names, values, function)

    def _write_checked(self, names: list[str], values: list[Any], function: str) -> bool:
        """Check every ``(name, value)`` as ``function``; apply them all if none is refused."""
        changes = []
        for name, value in zip(names, values):
            var = self.spec[name]
            value, problem = self._set_problem(var, value, function)
            if problem is not None:
                more = "; nothing was set" if len(names) > 1 else ""
                self.log_error(f"{function}: {problem}{more}")
                return False
            changes.append((var, value))
        inputs = False
        for var, value in changes:
            self.values[var.name] = value
            inputs = inputs or var.causality == "input"
        self._outputs_stale = True  # an input, or a parameter the outputs may follow
        if inputs:
            self._input_check = _UNCHECKED
        if self.initialized:
            for var, _ in changes:
                if var.causality != "input":
                    self._tune(var.name, function)
        return True

    def _set_problem(self, var: Variable, value: Any, function: str) -> tuple[Any, str | None]:
        """``(the value to store, None)`` if ``function`` may set ``var`` to ``value``, else
        ``(None, why)``."""
        name = var.name
        if var.causality == "output":
            return None, f"{name} is an output; it cannot be set"
        converted = _checked_value(value, var.type)
        if converted is _REFUSED:
            return None, f"{name} = {value!r} is not of type {self.TYPE_NAMES[var.type]}"
        if var.causality == "input" or not self.initialized:
            # Inputs are checked at each step; parameters as a whole at exitInitializationMode.
            return converted, None
        if var.effective_variability != "tunable":
            return None, (f"{name} is a fixed parameter; it cannot be changed after "
                          f"initialization (the value {self.values[name]!r} is kept)")
        problem = var.check(converted)
        if problem is not None:
            return None, f"{problem}; the previous value {self.values[name]!r} is kept"
        return converted, None

    def _tune(self, name: str, function: str) -> None:
        try:
            self.on_tunable_change(name)
        except Exception as exc:  # noqa: BLE001 (an exception would be Fatal and crash the host)
            self.log_error(f"{function} failed: {type(exc).__name__}: {exc}")

    def _checked_names(self, vrs: list[int], type_: str, function: str) -> list[str] | None:
        """The variable names of ``vrs`` if each is a variable of ``type_``, else ``None`` with
        an error logged that names the first wrong reference (the callers remember the lists
        they checked: ``_readers``, ``_set_plans``)."""
        problem = self._reference_problem(vrs, type_)  # a wrong reference or type
        if problem is not None:
            self.log_error(f"{function}: {problem}; nothing was {'read' if 'Get' in function else 'set'}")
            return None
        return [self._name_of[vr] for vr in vrs]

    def _reference_problem(self, vrs: list[int], type_: str) -> str | None:
        kind = self.TYPE_NAMES[type_]
        for vr in vrs:
            vr &= _U32
            if vr >= len(self._name_of):
                other = self.other_reference(vr)
                if other is not None and other[1] == kind:  # got by the adapter, never set
                    return f"value reference {vr} is {other[0]}, which cannot be set"
                if other is not None:
                    return f"value reference {vr} is {other[0]}, of type {other[1]}, not {kind}"
                return f"value reference {vr} (asked for as {kind}) is not a variable of this FMU"
            if self._type_of[vr] != type_:
                return (f"value reference {vr} is {self._name_of[vr]}, of type "
                        f"{self.TYPE_NAMES[self._type_of[vr]]}, not {kind}")
        return None

    def other_reference(self, vr: int) -> tuple[str, str] | None:
        """``(description, FMI type)`` of the adapter's own variable ``vr`` (beyond
        ``VARIABLES``), for messages; ``None`` if there is none."""
        return None

    def _write(self, name: str, value: Any, function: str) -> bool:
        """Set ``name`` to ``value`` as ``function`` does (pythonfmu's single-variable path),
        or refuse it with nothing changed; whether it was set."""
        if self.phase == TERMINATED:
            self.log_error(f"{function} refused: the FMU is terminated")
            return False
        return self._write_checked([name], [value], function)

    def start_at(self, start_time: float, function: str) -> bool:
        """Take the host's start time [s] (before the first step); whether it was taken."""
        if _checked_value(start_time, "Real") is _REFUSED or not math.isfinite(start_time):
            self.log_error(f"{function}: start time {start_time!r} is not finite")
            return False
        self.start_time = self.time = float(start_time)
        self.mark_outputs_stale()
        return True

    def _start_time_from_loader(self, start_time: float, function: str) -> bool:
        if self.phase != INITIALIZATION or self.initialized:
            self.log_error(f"{function}: value reference {START_TIME_VR} (the start time passed on "
                           f"by the FMU's loader) is set in initialization mode only")
            return False
        return self.start_at(start_time, f"{self.FMI}EnterInitializationMode")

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
        problem = self.core_problem(state, values)
        if problem is not None:
            raise ValueError(problem)

    # ------------------------------------------------------------------ FMU state
    # pythonfmu and pythonfmu3 call these for Get/Set/Serialize/DeSerializeFMUstate.  They
    # must not raise (that would be Fatal): a refused state is logged (the status is Error).
    @classmethod
    def state_identity(cls) -> str:
        """What an FMU state of this FMU says it is: the model and the FMI version."""
        return f"{cls.__name__} ({cls.FMI})"

    def _get_fmu_state(self) -> dict[str, Any]:
        try:
            return {"model": self.state_identity(), "values": dict(self.values),
                    "initialized": self.initialized, "config_error": self.config_error,
                    "phase": self.phase, "start_time": self.start_time, "time": self.time,
                    "core": snapshot(self.core_state())}
        except Exception as exc:  # noqa: BLE001
            self.log_error(f"{self.FMI}Get{self.FMU_STATE} failed: {type(exc).__name__}: {exc}")
            return {"invalid": f"the state could not be taken ({exc})"}

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        problem = self.foreign_state(state)
        if problem is not None:
            self.log_error(f"{self.FMI}Set{self.FMU_STATE}: FMU state not restored: {problem}")
            return
        values = dict(state["values"])
        try:
            self.restore_core_state(snapshot(state["core"]), values)
        except Exception as exc:  # noqa: BLE001 (a state from outside: any failure refuses it)
            self.log_error(f"{self.FMI}Set{self.FMU_STATE}: FMU state not restored: "
                           f"{exc or type(exc).__name__}")
            return
        self.values = values
        self.initialized = state["initialized"]
        self.config_error = state["config_error"]
        self.phase = state["phase"]  # the whole FMU is restored, its mode included (as fmusim assumes)
        self.start_time, self.time = float(state["start_time"]), float(state["time"])
        self._input_check = _UNCHECKED
        self.mark_outputs_stale()

    @classmethod
    def foreign_state(cls, state: Any) -> str | None:
        """Why ``state`` is not an FMU state of this FMU, or ``None``: every field but the
        behaviour's ``core`` is checked (:meth:`core_problem` checks that)."""
        if not isinstance(state, dict):
            return "not an FMU state of this FMU"
        if "invalid" in state:
            return str(state["invalid"])
        if state.get("model") != cls.state_identity():
            return (f"it is a state of {state.get('model') or 'another FMU'}, not of "
                    f"{cls.state_identity()}")
        names = {v.name for v in cls.VARIABLES}
        if not isinstance(state.get("values"), dict) or set(state["values"]) != names:
            return "its variables are not this FMU's (saved by another build of it)"
        missing = {"initialized", "config_error", "phase", "start_time", "time", "core"} - set(state)
        if missing:
            return f"it lacks {', '.join(sorted(missing))}"
        return cls._field_problem(state)

    @classmethod
    def _field_problem(cls, state: dict[str, Any]) -> str | None:
        problem = (boolean(state["initialized"], "initialized")
                   or optional(text)(state["config_error"], "config_error")
                   or finite(state["start_time"], "start_time") or finite(state["time"], "time"))
        if problem is not None:
            return problem
        if state["phase"] not in PHASES:
            return f"its mode {state['phase']!r} is none of FMI's"
        if state["initialized"] != (state["phase"] in (SIMULATING, TERMINATED)):
            return f"initialized = {state['initialized']!r} does not fit its mode {state['phase']!r}"
        values = state["values"]
        for var in cls.VARIABLES:
            problem = _VALUE_SCHEMA[var.type](values[var.name], f"values.{var.name}")
            if problem is not None:
                return problem
        if state["initialized"] and state["config_error"] is None:  # checked at initialization
            for var in cls.VARIABLES:
                if var.causality == "parameter":
                    problem = var.check(values[var.name])
                    if problem is not None:
                        return f"values.{problem}"
        return None

    @classmethod
    def core_problem(cls, core: Any, values: dict[str, Any]) -> str | None:
        """Why ``core`` (an FMU state's ``core``, from outside) cannot be restored for the
        parameter ``values``, or ``None``.  Without a :meth:`core_state` it must be ``None``."""
        return none(core, "core")

    @staticmethod
    def _fmu_state_to_bytes(state: dict[str, Any]) -> bytes:
        return encode_state(state)

    @classmethod
    def _fmu_state_from_bytes(cls, data: bytes) -> dict[str, Any]:
        """The state in ``data``, or ``{"invalid": why}``: the loader refuses such a state at
        deserialization (pythonfmu calls this on the class, so it cannot log)."""
        try:
            state = decode_state(data)
        except StateFormatError as exc:
            return {"invalid": str(exc)}
        except Exception as exc:  # noqa: BLE001
            return {"invalid": f"not an FMU state of this FMU ({type(exc).__name__}: {exc})"}
        problem = cls.foreign_state(state) or cls.core_problem(state["core"], state["values"])
        return state if problem is None else {"invalid": problem}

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
        """A message naming the first input that is non-finite or outside its range, else ``None``.

        Cached until an input is written or a state restored (it is asked for at every
        output refresh and every step)."""
        if self._input_check is _UNCHECKED:
            values = self.values
            self._input_check = None
            for var in self._inputs:
                problem = var.check(values[var.name])
                if problem is not None:
                    self._input_check = "input " + problem
                    break
        return self._input_check

    def check_step_size(self, step_size: float, limit: float) -> str | None:
        """A message if the communication step is not in (0, ``limit``] seconds."""
        if not math.isfinite(step_size) or step_size <= 0.0 or step_size > limit:
            return (f"communication step size {step_size!r} s is not valid; "
                    f"expected 0 < h <= {limit:g} s")
        return None

    # ------------------------------------------------------------------ logging
    def log_error(self, msg: str) -> None:
        self.log(msg, self.STATUS.error, "logStatusError")

    def log_warning(self, msg: str) -> None:
        self.log(msg, self.STATUS.warning, "logStatusWarning")

    def log_discard(self, msg: str) -> None:
        self.log(msg, self.STATUS.discard, "logStatusDiscard")

    def log_event(self, msg: str) -> None:
        self.log(msg, self.STATUS.ok, "logEvents")

    def refuse_step(self, msg: str) -> bool:
        """Log ``msg`` as a discarded step and return ``False`` (``Discard``)."""
        self.log_discard(msg)
        return False

    # ------------------------------------------------------------------ modelDescription
    def used_units(self) -> list[str]:
        """Names of the units the variables use, sorted (their ``UnitDefinitions``)."""
        return sorted({v.unit for v in self.VARIABLES if v.unit})


def range_attributes(var: Variable) -> dict[str, str]:
    """``min``/``max`` of a Real or Integer variable as modelDescription attributes."""
    if var.type not in ("Real", "Integer"):
        return {}
    return {key: _xml_number(value, var.type) for key, value in (("min", var.min), ("max", var.max))
            if value is not None}


def start_attribute(var: Variable) -> str | None:
    """The ``start`` of a Real variable as the modelDescription writes it, round-trip (the
    shortest repr that reads back as the same double: at most 17 significant digits)."""
    return _xml_number(var.start, "Real") if var.type == "Real" and var.start is not None else None


def _xml_number(value: float, type_: str) -> str:
    return str(int(value)) if type_ == "Integer" else repr(float(value))
