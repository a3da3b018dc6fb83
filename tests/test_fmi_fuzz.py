"""A stateful fuzz test of the FMUs' FMI functions against a model of FMI and docs/fmi-statuses.md.

Hypothesis (:class:`~hypothesis.stateful.RuleBasedStateMachine`) draws sequences of raw FMI
calls (``tests/fmi_call_driver.py``, one driver process per example, so a crash or a hang is a
finding, not a dead test run): every call of the co-simulation interface, in and out of order,
with valid and invalid value references, values (NaN, +-inf, huge, out of range, bytes that are
not UTF-8), step sizes and communication points, and FMU states (live, freed, stale, and bytes:
serialized, truncated, garbage, corrupt but well formed, another FMU's), and short fixed
sequences (``KNOWN_CASES``) for the refusals random ones rarely reach.  The model knows the
FMI state machine, the FMU's clock, which value references exist and what they are, the FMU
states and blobs, and predicts the statuses the table allows.  After every call:

- no crash, no hang (a call answers within ``SDMRAC_FUZZ_TIMEOUT`` s), no Fatal;
- the status is one the model expects;
- a refused call (Error, Discard) changes no readable value (every declared variable is read
  after each call), nor the host's ``*FMUstate``; it carries a message;
- the last successful time of a step is the FMU's own time; a restored state reads as saved.

Each failure is reported once per kind and function, shrunk to a minimal sequence.

Settings (environment variables): ``SDMRAC_FUZZ_EXAMPLES`` (sequences per FMU and version),
``SDMRAC_FUZZ_STEPS`` (calls per sequence), ``SDMRAC_FUZZ_SEED``, ``SDMRAC_FUZZ_TIMEOUT``,
``SDMRAC_FUZZ_SKIP`` (rules left out, comma-separated: to look past a finding),
``SDMRAC_FUZZ_IGNORE`` (kinds of findings not
reported, comma-separated: to see what a finding would hide), ``SDMRAC_FUZZ_SHRINK=0`` (report the sequences as found), ``SDMRAC_FUZZ_COLLECT=1`` (note
every finding and go on in a new driver process; the test fails at the end with a count of
each kind: a survey of a build with many findings), and
``SDMRAC_FUZZ_BUILD``: a folder of built FMUs to test instead of this tree's (e.g. another
commit's ``sdmrac build --build-dir DIR`` and ``--fmi 3`` output).  The smoke test runs a few
sequences with a fixed seed; ``-m slow`` runs the campaign over the three FMUs, FMI 2.0 and 3.0.
"""
from __future__ import annotations

import functools
import json
import math
import os
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import pytest
from fmpy import read_model_description
from hypothesis import HealthCheck, Phase, seed, settings
from hypothesis import strategies as st
from hypothesis.stateful import (RuleBasedStateMachine, initialize, precondition, rule,
                                 run_state_machine_as_test)

from cosim.native_loader import loader_unavailable
from fmu_controller.config import HEDGING
from tests.fmi_call_driver import Session

pytestmark = pytest.mark.skipif(loader_unavailable() is not None, reason=str(loader_unavailable()))

RESERVED_VR = 0xFFFFFFF0  # the loader's own (fmu_common.host_protocol.START_TIME_VR)
NONE, INSTANTIATED, INITIALIZATION, SIMULATING, TERMINATED = (
    "no instance", "instantiated", "initialization", "simulating", "terminated")
#: The largest step each FMU takes (docs/fmi-statuses.md), by model identifier prefix.
STEP_LIMIT = {"ScenarioCommand": 1000.0}
CLOCK_REFUSAL = re.compile(r"DoStep at t = .* refused: the FMU is at t = ")
#: A few values per parameter or input that reach a path of their own: a sensor noise, an
#: actuator delay, measured hedging, a blow-up (U_bump), outputs that depend on the value.
INTERESTING = {"phi0": [0.5], "p0": [0.3], "W0": [50.0], "U_bump": [-50.0],
               "sensor_noise_phi": [0.01], "sensor_noise_p": [0.05], "delta_a_delay": [0.05],
               "scenario_start": [2.0], "hedging": ["measured"], "phi": [0.3], "p": [-0.2],
               "r": [0.4], "delta_a": [0.1], "delta_a_applied": [0.05]}


def setting(name: str, default: int) -> int:
    return int(os.environ.get(f"SDMRAC_FUZZ_{name}", default))


# ---------------------------------------------------------------- what the model knows
@dataclass(frozen=True)
class Var:
    vr: int
    name: str
    type: str
    causality: str
    variability: str
    low: float | None
    high: float | None

    def in_range(self, value) -> bool:
        if self.type == "String" or isinstance(value, dict):
            return True
        if isinstance(value, str):  # "nan", "inf", "-inf"
            return False
        return (self.low is None or value >= self.low) and (self.high is None or value <= self.high)


@dataclass(frozen=True)
class Described:
    """What the modelDescription says about one FMU."""

    path: Path
    version: int
    identifier: str
    variables: tuple[Var, ...]

    @classmethod
    def read(cls, path: Path) -> "Described":
        md = read_model_description(str(path))
        number = lambda x: None if x in (None, "") else float(x)  # noqa: E731
        variables = tuple(Var(v.valueReference, v.name, v.type, v.causality, v.variability or "",
                              number(v.min), number(v.max)) for v in md.modelVariables)
        return cls(path, 3 if md.fmiVersion.startswith("3") else 2,
                   md.coSimulation.modelIdentifier, variables)

    def of(self, *, causality=None, type_=None, settable=None) -> list[Var]:
        out = [v for v in self.variables if (causality is None or v.causality in causality)
               and (type_ is None or v.type == type_)]
        return [v for v in out if settable is None or (v.causality in ("input", "parameter")) == settable]

    @property
    def step_limit(self) -> float:
        return next((h for prefix, h in STEP_LIMIT.items() if self.identifier.startswith(prefix)), 10.0)

    @property
    def unknown_vr(self) -> int:
        return max(v.vr for v in self.variables) + 1000


@dataclass
class Saved:
    """What an FMU state holds, as the model knows it."""

    phase: str
    time: float
    config_failed: bool
    bad_inputs: frozenset
    bad_parameters: frozenset
    parameters: dict
    applied_set: bool
    values: dict | None


@dataclass
class Model:
    phase: str = NONE
    time: float = 0.0
    config_failed: bool = False
    bad_inputs: frozenset = frozenset()
    bad_parameters: frozenset = frozenset()
    #: the parameters set by an accepted call, by name
    parameters: dict = field(default_factory=dict)
    #: whether an accepted set gave the controller's delta_a_applied a value
    applied_set: bool = False
    #: slot -> "null" | "stale" | Saved (a live state)
    slots: dict = field(default_factory=lambda: {"a": "null", "b": "null", "z": "null"})
    #: blob name -> Saved (bytes of a state of this FMU) or the kind of bad bytes
    blobs: dict = field(default_factory=dict)

    def saved(self, values) -> Saved:
        return Saved(self.phase, self.time, self.config_failed, self.bad_inputs,
                     self.bad_parameters, dict(self.parameters), self.applied_set, values)

    def restore(self, saved: Saved) -> None:
        self.phase, self.time, self.config_failed = saved.phase, saved.time, saved.config_failed
        self.bad_inputs, self.bad_parameters = saved.bad_inputs, saved.bad_parameters
        self.parameters, self.applied_set = dict(saved.parameters), saved.applied_set

    def measured_hedging(self) -> bool:
        """docs/fmi-statuses.md: with ``hedging = measured`` a step needs ``delta_a_applied``."""
        return self.parameters.get("hedging") in ("measured", HEDGING.index("measured"))


# ---------------------------------------------------------------- findings
_KINDS: dict[str, type] = {}


class Finding(AssertionError):
    """A call that did not do what FMI and docs/fmi-statuses.md say."""


class Restarted(Exception):
    """A finding was noted (collect mode) and the driver restarted: the rule ends here."""


#: Collect mode's findings: ``{"kind: function": (count, first text, the calls before it)}``.
FOUND: dict[str, tuple[int, str, list]] = {}


def finding(kind: str, function: str, text: str) -> Finding:
    """A failure of its own class per kind and function, so Hypothesis reports (and shrinks)
    each one separately."""
    key = f"{kind}: {function}"
    if key not in _KINDS:
        _KINDS[key] = type(re.sub(r"\W+", "_", key).strip("_"), (Finding,), {})
    return _KINDS[key](f"{key}: {text}")


def collected(rule_function):
    """A rule that ends quietly when collect mode noted a finding (see FmiCalls.report)."""
    @functools.wraps(rule_function)
    def run(self, *args, **kwargs):
        try:
            rule_function(self, *args, **kwargs)
        except Restarted:
            pass
    return run


# ---------------------------------------------------------------- the values drawn
FLOATS = st.one_of(st.sampled_from([0.0, 0.5, -1.25, 3.0]), st.floats(-2.0, 2.0, allow_nan=False),
                   st.sampled_from(["nan", "inf", "-inf", 1e308, -1e308, 1e7]))
INTEGERS = st.one_of(st.integers(-3, 40), st.sampled_from([2**31 - 1, -(2**31)]))
STRINGS = st.one_of(st.sampled_from(["mrac", "dmrac", "paper", "", "x" * 300, "naïve"]),
                    st.sampled_from([{"hex": "ff"}, {"hex": "c3"}, {"hex": "eda080"}, {"hex": "61ff62"}]))
VALUES = {"Real": FLOATS, "Float64": FLOATS, "Integer": INTEGERS, "Int32": INTEGERS,
          "Boolean": st.sampled_from([0, 1]), "String": STRINGS}
TIMES = st.sampled_from([0.0, 1.5, -3.0, 1e6, "nan", "inf"])
STEP_TIMES = st.sampled_from(["now", "now", "now", "ahead", "back", "nan", "inf"])
#: 1e-12 moves no clock beyond t = 1e-4 (``t + h == t``): Discard, and the instance not stuck
STEP_SIZES = st.sampled_from([0.01, 0.01, 0.1, 1.0, 10.0, 0.0, -0.01, "nan", "inf", 1e9, 1e-12])
#: A value of each type for the loader's private value reference (FMI 3.0 has all four setters)
RESERVED_VALUES = {"Real": 123.0, "Float64": 123.0, "Int32": -7, "Boolean": 1, "String": "x"}
CORRUPT_FIELDS = [("time", "x"), ("start_time", [1]), ("initialized", "yes"), ("core", "garbage"),
                  ("values", "x"), ("phase", "flying"), ("model", "another"), ("config_error", 7)]
SLOTS = st.sampled_from(["a", "b"])


def finite_number(value) -> bool:
    return not isinstance(value, (str, dict)) and math.isfinite(value)


def utf8(value) -> bool:
    if not isinstance(value, dict):
        return True
    try:
        bytes.fromhex(value["hex"]).decode("utf-8")
    except UnicodeDecodeError:
        return False
    return True


# ---------------------------------------------------------------- the machine
class FmiCalls(RuleBasedStateMachine):
    """One FMU instance driven call by call; set ``fmu`` and ``foreign`` in a subclass."""

    fmu: Described
    foreign: Path  # an FMU of another model, whose state bytes are foreign here
    timeout: float = 60.0

    def __init__(self) -> None:
        super().__init__()
        self.session = Session([self.fmu.path, self.foreign], timeout=self.timeout)
        self.model = Model()
        self.values: dict | None = None
        self.calls: list = []
        self.restarting = False
        self.restarts = 0  # collect mode's restarts: a fixed sequence ends at one

    def teardown(self) -> None:
        self.session.close()

    def report(self, kind: str, function: str, text: str) -> None:
        """Fail with the finding; in collect mode (``SDMRAC_FUZZ_COLLECT=1``) note it and go on
        in a new driver process, from no instance (what follows a finding would only echo it)."""
        if kind in os.environ.get("SDMRAC_FUZZ_IGNORE", "").split(","):
            return
        if not setting("COLLECT", 0):
            raise finding(kind, function, text)
        key = f"{kind}: {function}"
        count, first, calls = FOUND.get(key, (0, text, self.calls[-12:]))
        FOUND[key] = (count + 1, first, calls)
        self.session.close()
        self.session = Session([self.fmu.path, self.foreign], timeout=self.timeout)
        self.model, self.values, self.calls = Model(), None, []
        self.restarts += 1
        if not function.startswith("instantiate") and not self.restarting:  # (else it would
            self.restarting = True  # find the same again, and again)
            try:
                self.start(SIMULATING)
            finally:
                self.restarting = False
        raise Restarted

    # ------------------------------------------------------------ running one call
    def do(self, call: list, expected: set, *, keeps_values: bool = True, what: str = "") -> dict:
        """Make ``call`` and check it; ``what`` names the case drawn (for the findings' kinds)."""
        function = f"{call[0]} ({what})" if what else call[0]
        self.calls.append(call)
        record = self.session.call(call)
        if isinstance(record, str):
            self.report(record.split(" ")[0], function,
                          f"{record} at {call}\n{self.session.error_output()}")
        status, messages = record["status"], record["messages"]
        if status == "fatal" or any(m[0] == "fatal" for m in messages):
            self.report("Fatal", function, f"{call} -> {status} {messages}")
        if status not in expected:
            self.report("unexpected status", function,
                          f"{call} -> {status}, the model expects {sorted(map(str, expected))} "
                          f"({self.model.phase}); messages {messages}")
        refused = status in ("error", "discard", "NULL")
        if refused and keeps_values and self.values is not None and record["values"] is not None \
                and record["values"] != self.values:
            changed = {k: (self.values[k], v) for k, v in record["values"].items()
                       if self.values.get(k) != v}
            self.report("a refused call changed values", function, f"{call} -> {status}: {changed}")
        if refused and self.model.phase != NONE and not any(m[0] in ("error", "discard") for m in messages):
            self.report("a refusal without a message", function, f"{call} -> {status}")
        if record["values"] is not None or function == "free":
            self.values = record["values"]
        return record

    def live(self) -> bool:
        return self.model.phase != NONE

    def error_unless(self, condition: bool) -> set:
        return {"ok"} if condition else {"error"}

    # ------------------------------------------------------------ instances
    @initialize(phase=st.sampled_from([INSTANTIATED, INITIALIZATION, INITIALIZATION, SIMULATING,
                                       SIMULATING]), t0=st.sampled_from([0.0, 0.0, 1e6]))
    @collected
    def start(self, phase: str, t0: float = 0.0) -> None:
        """Most sequences start from a live instance in one of its modes (some at a large t)."""
        self.instantiate()
        if phase != INSTANTIATED:
            self.setup_experiment(t0)
            self.enter_initialization(t0)
        if phase == SIMULATING:
            self.exit_initialization()

    @precondition(lambda self: not self.live())
    @rule()
    @collected
    def instantiate(self) -> None:
        self.do(["instantiate"], {"ok"})
        self.model = Model(INSTANTIATED, blobs=self.model.blobs,
                           slots={k: "stale" if v != "null" else v for k, v in self.model.slots.items()})

    @rule(variant=st.sampled_from([{"name": None}, {"token": None}, {"token": "{not-this-fmu}"},
                                   {"location": None}, {"location": "/no/such/folder/"},
                                   {"location": "file:///no/such%20folder"}, {"name": {"hex": "ff"}}]))
    @collected
    def instantiate_wrongly(self, variant: dict) -> None:
        record = self.do(["instantiate", variant], {"NULL"}, what=json.dumps(variant))
        if not any(m[0] == "error" for m in record["messages"]):
            self.report("a refusal without a message", "instantiate", f"{variant}")

    @rule()
    @collected
    def free(self) -> None:
        self.do(["free"], {None})
        self.model.phase = NONE
        self.model.slots = {k: "stale" if v != "null" else v for k, v in self.model.slots.items()}

    @rule()
    @collected
    def reset(self) -> None:
        self.do(["reset"], self.error_unless(self.live()), keeps_values=False)
        if self.live():
            self.model = replace(self.model, phase=INSTANTIATED, time=0.0, config_failed=False,
                                 bad_inputs=frozenset(), bad_parameters=frozenset(),
                                 parameters={}, applied_set=False)

    # ------------------------------------------------------------ the state machine
    @rule(t0=TIMES)
    @collected
    def setup_experiment(self, t0) -> None:
        if self.fmu.version == 3:
            return
        ok = self.model.phase == INSTANTIATED and finite_number(t0)
        self.do(["setup", t0], self.error_unless(ok))
        if ok:
            self.model.time = t0

    @rule(t0=TIMES)
    @collected
    def enter_initialization(self, t0) -> None:
        ok = self.model.phase == INSTANTIATED and (self.fmu.version == 2 or finite_number(t0))
        self.do(["enter", t0], self.error_unless(ok), what=f"t0 {t0}")
        if ok:
            self.model.phase = INITIALIZATION
            if self.fmu.version == 3:
                self.model.time = t0

    @rule()
    @collected
    def exit_initialization(self) -> None:
        if self.model.phase != INITIALIZATION:
            self.do(["exit"], {"error"})
            return
        # a parameter outside its range fails the initialization (other checks may too)
        before = self.values
        record = self.do(["exit"], {"error"} if self.model.bad_parameters else {"ok", "error"},
                         keeps_values=False)
        self.model.phase = SIMULATING
        self.model.config_failed = record["status"] == "error"
        if record["status"] == "ok" and before is not None and record["values"] is not None:
            stale = {v.name: (before.get(f"{v.type}:{v.vr}"), record["values"].get(f"{v.type}:{v.vr}"))
                     for v in self.fmu.of(causality=("output",))
                     if before.get(f"{v.type}:{v.vr}") != record["values"].get(f"{v.type}:{v.vr}")}
            if stale:  # docs/fmi-statuses.md: outputs follow inputs and parameters there
                self.report("an output read in initialization mode is not its value at exit",
                            "exit", f"(read, at exit): {stale}")

    @rule()
    @collected
    def terminate(self) -> None:
        ok = self.model.phase == SIMULATING
        self.do(["terminate"], self.error_unless(ok))
        if ok:
            self.model.phase = TERMINATED

    # ------------------------------------------------------------ values
    @rule(data=st.data(), kind=st.sampled_from(["valid", "valid", "other type", "unknown", "reserved"]))
    @collected
    def get(self, data, kind: str) -> None:
        variables = list(self.fmu.variables)
        var = data.draw(st.sampled_from(variables))
        type_, vrs = var.type, [var.vr]
        if kind == "valid":
            same = [v for v in variables if v.type == type_]
            vrs = [v.vr for v in data.draw(st.lists(st.sampled_from(same), min_size=1, max_size=3))]
        elif kind == "other type":
            others = sorted({v.type for v in variables} - {type_}) or ["Boolean"]
            type_ = data.draw(st.sampled_from(others))
        elif kind == "unknown":
            vrs = [var.vr, self.fmu.unknown_vr]
        else:
            type_ = "Float64" if self.fmu.version == 3 else "Real"
            vrs = [RESERVED_VR]
        self.do(["get", type_, vrs], self.error_unless(self.live() and kind == "valid"), what=kind)

    @rule(data=st.data(), kind=st.sampled_from(["input", "input", "parameter", "parameter",
                                                 "output", "mixed", "mixed", "mixed input",
                                                 "unknown", "reserved", "reserved", "time"]))
    @collected
    def set(self, data, kind: str) -> None:
        settable = self.fmu.of(causality=("input", "parameter"))
        inputs = self.fmu.of(causality=("input",)) or settable
        pool = {"input": inputs, "mixed input": inputs,
                "parameter": self.fmu.of(causality=("parameter",)) or settable}.get(kind, settable)
        var = data.draw(st.sampled_from(pool))
        values = [data.draw(VALUES[var.type])]
        type_, vrs = var.type, [var.vr]
        outputs = self.fmu.of(causality=("output",), type_=var.type)
        if kind == "output":
            var = data.draw(st.sampled_from(self.fmu.of(causality=("output",))))
            type_, vrs, values = var.type, [var.vr], [data.draw(VALUES[var.type])]
        elif kind.startswith("mixed") and outputs:  # a valid value and a refused one in one call
            vrs.append(data.draw(st.sampled_from(outputs)).vr)
            values.append(values[0])
        elif kind == "unknown":
            vrs.append(self.fmu.unknown_vr)
            values.append(values[0])
        elif kind == "reserved":
            type_ = data.draw(st.sampled_from(["Float64", "Int32", "Boolean", "String"])
                              if self.fmu.version == 3 else st.just("Real"))
            vrs, values = [RESERVED_VR], [RESERVED_VALUES[type_]]
            kind = f"reserved {type_}"
        elif kind == "time":
            independent = [v for v in self.fmu.variables if v.causality == "independent"]
            if independent:
                type_, vrs, values = independent[0].type, [independent[0].vr], [5.0]
        named = [v for v in self.fmu.variables if v.vr in vrs and v.type == type_]
        what = kind if all(utf8(x) for x in values) else f"{kind}, not UTF-8"
        self.do(["set", type_, vrs, values], self.set_expected(named, vrs, values), what=what)

    def set_expected(self, named: list, vrs: list, values: list) -> set:
        m = self.model
        if not self.live() or len(named) != len(vrs) or m.phase == TERMINATED:
            return {"error"}
        if any(v.causality not in ("input", "parameter") for v in named):
            return {"error"}
        if not all(utf8(x) for x in values):
            return {"error"}
        initialized = m.phase == SIMULATING
        for var, value in zip(named, values):
            if var.causality == "parameter" and initialized and (
                    var.variability != "tunable" or not var.in_range(value)):
                return {"error"}
        for var, value in zip(named, values):
            bad = not var.in_range(value) or (var.type in ("Real", "Float64") and not finite_number(value))
            if var.causality == "input":
                m.bad_inputs = m.bad_inputs | {var.name} if bad else m.bad_inputs - {var.name}
                m.applied_set = m.applied_set or var.name == "delta_a_applied"
            elif not initialized:
                m.bad_parameters = m.bad_parameters | {var.name} if bad else m.bad_parameters - {var.name}
                m.parameters[var.name] = value
        return {"ok"}

    @precondition(lambda self: self.model.phase in (INSTANTIATED, INITIALIZATION))
    @rule(data=st.data())
    @collected
    def set_interesting(self, data) -> None:
        """A parameter or input set to a value that reaches a path of its own (INTERESTING)."""
        var = data.draw(st.sampled_from([v for v in self.fmu.of(settable=True)
                                         if v.name in INTERESTING]))
        value = data.draw(st.sampled_from(INTERESTING[var.name]))
        if var.name == "hedging" and var.type != "String":  # a choice's Integer code
            value = HEDGING.index(value)
        self.do(["set", var.type, [var.vr], [value]], self.set_expected([var], [var.vr], [value]),
                what=f"{var.name} = {value}")

    # ------------------------------------------------------------ fixed sequences
    @rule(data=st.data())
    @collected
    def known_case(self, data) -> None:
        """A short fixed sequence, on a new instance, that reaches a refusal random sequences
        rarely meet (KNOWN_CASES)."""
        cases = [name for name, applies in KNOWN_CASES.items() if applies(self.fmu)]
        if cases:
            getattr(self, data.draw(st.sampled_from(cases)))()

    def in_order(self, *calls) -> bool:
        """Make the calls (each a callable and its arguments) until one is a finding; whether
        all were made."""
        restarts = self.restarts
        for method, *arguments in calls:
            method(*arguments)
            if self.restarts != restarts:
                return False
        return True

    def new_instance(self, t0: float, parameters: dict, *then) -> bool:
        """Free the instance, make one with ``parameters``, enter Initialization Mode at ``t0``."""
        first = [(self.free,)] if self.live() else []
        return self.in_order(
            *first, (self.instantiate,),
            *((self.set_named, name, value) for name, value in parameters.items()),
            (self.setup_experiment, t0), (self.enter_initialization, t0), *then)

    def set_named(self, name: str, value) -> None:
        var = next(v for v in self.fmu.variables if v.name == name)
        if name == "hedging" and var.type != "String":  # a choice's Integer code
            value = HEDGING.index(value)
        self.do(["set", var.type, [var.vr], [value]], self.set_expected([var], [var.vr], [value]),
                what=f"{name} = {value}")

    def case_reserved_string(self) -> None:
        """FMI 3.0: the loader's private value reference set as a String in Initialization Mode."""
        self.new_instance(0.0, {}, (functools.partial(
            self.do, ["set", "String", [RESERVED_VR], ["x"]], {"error"},
            what="reserved String in initialization"),))

    def case_refused_applied(self) -> None:
        """Measured hedging: a refused set of delta_a_applied (with an output) does not set it,
        so the step is Discard."""
        applied = next(v for v in self.fmu.variables if v.name == "delta_a_applied")
        output = self.fmu.of(causality=("output",), type_=applied.type)[0]
        self.new_instance(0.0, {"hedging": "measured"}, (self.exit_initialization,),
                          (functools.partial(self.do, ["set", applied.type, [applied.vr, output.vr],
                                             [9999.0, 9999.0]], {"error"},
                                             what="delta_a_applied with an output"),),
                          (self.step, "now", 0.01))

    def case_delay_tiny_step(self) -> None:
        """An actuator delay at t = 1e6: a step too small to move the clock is Discard, and the
        instance is not stuck (the next step keeps the host's clock)."""
        if self.new_instance(1e6, {"delta_a_delay": 0.05}, (self.exit_initialization,),
                             (self.step, "now", 1e-12), (self.step, "now", 0.01)) \
                and self.model.time == 1e6 and not self.model.config_failed:
            self.report("a step too small left the instance stuck", "step",
                        f"{self.calls[-2:]}: the next valid step was refused")

    def case_blow_up(self) -> None:
        """The plant's state blows up inside a long step (U_bump = -50): Discard, not Error."""
        self.new_instance(0.0, {"U_bump": -50.0}, (self.exit_initialization,),
                          (self.step, "now", 10.0))

    # ------------------------------------------------------------ steps
    @rule(when=STEP_TIMES, h=STEP_SIZES)
    @collected
    def step(self, when: str, h) -> None:
        m = self.model
        t = {"now": m.time, "ahead": m.time + 1.0, "back": m.time - 1.0}.get(when, when)
        valid_h = finite_number(h) and 0.0 < h <= self.fmu.step_limit
        if m.phase != SIMULATING:
            expected = {"error"}
        why = ""  # why the model expects a Discard where the step is otherwise valid
        if m.phase == SIMULATING and when == "now" and valid_h and not m.config_failed \
                and not m.bad_inputs:
            why = ("h does not move the clock" if t + h == t else
                   "measured hedging, delta_a_applied never set"
                   if m.measured_hedging() and not m.applied_set else "")
        if m.phase != SIMULATING:
            expected = {"error"}
        elif when != "now" or not valid_h or m.config_failed or m.bad_inputs or why:
            expected = {"discard"}
        else:
            expected = {"ok", "discard"}  # the plant's validity bound may refuse it
        what = ", ".join([f"t {when}, h {h}", *(f"{k} = {v}" for k, v in sorted(m.parameters.items())
                                                  if v in INTERESTING.get(k, ())), *filter(None, [why])])
        record = self.do(["step", t, h], expected, what=what)
        if record["status"] == "ok":
            m.time = t + h
        elif when == "now" and valid_h and any(CLOCK_REFUSAL.search(x[1]) for x in record["messages"]):
            self.report("the FMU lost the host's clock", "step", f"{record['messages']}")
        if self.fmu.version == 3 and m.phase == SIMULATING and record["out"] != m.time:
            self.report("lastSuccessfulTime is not the FMU's time", "step",
                          f"doStep({t}, {h}) -> {record['status']}: {record['out']}, the FMU is at {m.time}")

    @rule()
    @collected
    def last_successful_time(self) -> None:
        if self.fmu.version == 3:
            return
        record = self.do(["last_time"], self.error_unless(self.live()))
        if self.live() and record["out"] != self.model.time:
            self.report("lastSuccessfulTime is not the FMU's time", "fmi2GetRealStatus",
                          f"{record['out']}, the FMU is at {self.model.time}")

    # ------------------------------------------------------------ FMU states
    @rule(slot=SLOTS)
    @collected
    def get_state(self, slot: str) -> None:
        self.do(["get_state", slot], self.error_unless(self.live()))
        if self.live():
            self.model.slots[slot] = self.model.saved(self.values)

    @rule(slot=SLOTS)
    @collected
    def set_state(self, slot: str) -> None:
        saved = self.model.slots[slot]
        ok = self.live() and isinstance(saved, Saved)
        record = self.do(["set_state", slot], self.error_unless(ok), keeps_values=True,
                         what=f"saved {saved.phase}" if ok else "")
        if ok:
            self.model.restore(saved)
            if saved.values is not None and record["values"] != saved.values:
                changed = {k: (saved.values.get(k), v) for k, v in record["values"].items()
                           if saved.values.get(k) != v}
                self.report("a restored state reads other values", "set_state", f"{changed}")

    @rule(slot=SLOTS)
    @collected
    def save_and_restore(self, slot: str) -> None:
        """A state restored right after it was taken (in any mode: before initialisation too)."""
        self.get_state(slot)
        self.set_state(slot)

    @rule(slot=SLOTS)
    @collected
    def free_state(self, slot: str) -> None:
        held = self.model.slots[slot]
        ok = self.live() and held != "stale"
        self.do(["free_state", slot], self.error_unless(ok))
        if ok:
            self.model.slots[slot] = "null"

    @rule(slot=SLOTS)
    @collected
    def serialize(self, slot: str) -> None:
        saved = self.model.slots[slot]
        ok = self.live() and isinstance(saved, Saved)
        self.do(["serialize", slot], self.error_unless(ok))
        if ok:
            self.model.blobs[slot] = saved

    def valid_bytes(self, data) -> str | None:
        """The name of the bytes of a state of this FMU (serialized now if there are none)."""
        sources = sorted(name for name, blob in self.model.blobs.items() if isinstance(blob, Saved))
        if not sources and self.live():
            self.get_state("z")
            self.serialize("z")
            sources = ["z"]
        return data.draw(st.sampled_from(sources)) if sources else None

    def make_foreign(self) -> None:
        """The bytes of a state of the other FMU (instance 1), once per sequence."""
        if "foreign" in self.model.blobs:
            return
        for call in (["instantiate", {"i": 1}], ["get_state", "foreign", {"i": 1}],
                     ["serialize", "foreign", {"i": 1}]):
            self.calls.append(call)
            record = self.session.call(call)
            if isinstance(record, str) or record["status"] != "ok":
                self.report("the other FMU failed", call[0], f"{call} -> {record}")
        self.model.blobs["foreign"] = "another FMU's state"

    def bad_bytes(self, data, kind: str) -> str | None:
        """The name of bytes of ``kind`` that are no state of this FMU, made from a valid one."""
        if kind == "foreign":
            self.make_foreign()
            return "foreign"
        source = self.valid_bytes(data)
        if source is None:
            return None
        edit = list(data.draw(st.sampled_from(CORRUPT_FIELDS))) if kind == "field" else []
        if kind == "value":  # a value of the wrong type where a variable's belongs
            var = data.draw(st.sampled_from(self.fmu.variables))
            wrong = ["x", [1.0], {"a": 1}, None] if var.type != "String" else [3, [1], None]
            kind, edit = "field", [f"values.{var.name}", data.draw(st.sampled_from(wrong))]
        name = f"{kind}:{len(self.model.blobs)}"
        self.do(["blob", name, kind, source, *edit], {None})
        self.model.blobs[name] = f"{kind} {edit}"
        return name

    @rule(data=st.data(), slot=SLOTS, kind=st.sampled_from(
        ["saved", "saved", "truncated", "garbage", "empty", "field", "field", "value", "value",
         "foreign"]))
    @collected
    def deserialize(self, data, slot: str, kind: str) -> None:
        name = self.valid_bytes(data) if kind == "saved" else self.bad_bytes(data, kind)
        if name is None:
            return
        blob = self.model.blobs[name]
        ok = self.live() and isinstance(blob, Saved)
        record = self.do(["deserialize", name, slot], self.error_unless(ok), what=str(blob)[:40]
                         if not isinstance(blob, Saved) else "saved")
        if ok:
            self.model.slots[slot] = blob
        elif self.live() and record["out"] != {"kept": True}:
            self.report("a refused deserialization changed *FMUstate", "deserialize",
                          f"{blob}: {record['out']}")

    @rule()
    @collected
    def collect_garbage(self) -> None:
        self.do(["gc"], {None})


def _has(*names: str):
    return lambda fmu: set(names) <= {v.name for v in fmu.variables}


#: FmiCalls' fixed sequences (issue 28's items 3, 9, 11, 14), by method: the FMUs they apply to.
KNOWN_CASES = {"case_reserved_string": lambda fmu: fmu.version == 3,
               "case_refused_applied": _has("hedging", "delta_a_applied"),
               "case_delay_tiny_step": _has("delta_a_delay"),
               "case_blow_up": _has("U_bump")}


# ---------------------------------------------------------------- running it
def fmus_to_fuzz(request) -> dict[tuple[str, int], Path]:
    """``{(role, version): path}``: this tree's build, or ``SDMRAC_FUZZ_BUILD``'s FMUs."""
    folder = os.environ.get("SDMRAC_FUZZ_BUILD")
    if not folder:
        return {(role, v): path for v, built in ((2, request.getfixturevalue("fmus")),
                                                  (3, request.getfixturevalue("fmus3")))
                for role, path in built.items()}
    names = {"plant": "WingRockPlant", "controller": "SDMRACController", "command": "ScenarioCommand"}
    return {(role, v): Path(folder) / f"{name}{'-fmi3' if v == 3 else ''}.fmu"
            for role, name in names.items() for v in (2, 3)}


def _never(self) -> None:
    """A rule left out (``SDMRAC_FUZZ_SKIP``)."""


def machine_for(path: Path, foreign: Path, seed_value: int, timeout: float) -> type:
    described = Described.read(path)
    members = {"fmu": described, "foreign": foreign, "timeout": timeout}
    for name in filter(None, os.environ.get("SDMRAC_FUZZ_SKIP", "").split(",")):
        members[name] = rule()(precondition(lambda self: False)(_never))
    machine = type(f"FmiCalls_{described.identifier}_fmi{described.version}", (FmiCalls,), members)
    return seed(seed_value)(machine)


def fuzz(path: Path, foreign: Path, examples: int, steps: int, seed_value: int) -> None:
    machine = machine_for(path, foreign, seed_value, float(setting("TIMEOUT", 60)))
    FOUND.clear()
    run_state_machine_as_test(machine, settings=settings(
        max_examples=examples, stateful_step_count=steps, deadline=None, database=None,
        report_multiple_bugs=True,
        phases=(Phase.generate, Phase.shrink) if setting("SHRINK", 1) else (Phase.generate,),
        suppress_health_check=list(HealthCheck)))
    if FOUND:  # collect mode
        lines = [f"{count:4d} x {key}\n       first: {text[:400]}\n       after: {calls}"
                 for key, (count, text, calls) in sorted(FOUND.items())]
        FOUND.clear()
        pytest.fail(f"{len(lines)} kinds of findings on {path.name}:\n" + "\n".join(lines), pytrace=False)


@pytest.mark.parametrize("role, version", [("plant", 2), ("command", 3)])
def test_fuzz_smoke(request, role, version):
    """A few sequences with a fixed seed: the whole machinery, in seconds."""
    built = fmus_to_fuzz(request)
    fuzz(built[(role, version)], built[("command" if role == "plant" else "plant", version)],
         setting("EXAMPLES", 3), setting("STEPS", 25), setting("SEED", 28))


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("role", ["plant", "controller", "command"])
def test_fuzz_campaign(request, role, version):
    built = fmus_to_fuzz(request)
    fuzz(built[(role, version)], built[("command" if role != "command" else "plant", version)],
         setting("EXAMPLES", 40), setting("STEPS", 40), setting("SEED", 28))
