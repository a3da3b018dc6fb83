"""``docs/fmi-statuses.md`` against the FMUs: every FMI function, every refusal, its status.

Each row of the two tables ("Function | Refused when | Status | Message") is
driven here through fmpy, for every function the row names, on the built
FMUs; the status must be the row's and a message the FMU logged must match
the row's (``<...>`` matches anything).  The functions of the rows must be
exactly the ones the FMUs' binaries export.  A row without a scenario here,
or a scenario without a row, fails the test: the table and the code cannot
drift apart.
"""
from __future__ import annotations

import ctypes
import math
import re
import shutil
import subprocess
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest

from cosim.native_loader import PLATFORM_FOLDER, PYTHON_VARIABLE, exported_functions, loader_unavailable
from tests import native_hosts
from tests.fmi_call_driver import run_calls
from tests.fmi_driver import STATUS, Driven

pytestmark = pytest.mark.skipif(loader_unavailable() is not None, reason=str(loader_unavailable()))

DOC = Path(__file__).resolve().parent.parent / "docs" / "fmi-statuses.md"
H = 0.01
#: Rows this test does not drive, and why.
NOT_DRIVEN = {
    "the controller's training round does not finish within 120 s":
        "waits 120 s; the refusal is the same code path as any error in a get-state call",
}


@dataclass(frozen=True)
class Row:
    version: int
    functions: tuple[str, ...]  # () for "any instance function"
    when: str
    status: str
    message: str | None  # a pattern, None for "none"

    @property
    def key(self) -> str:
        """``when`` with the FMI version's prefix made generic (``fmi*``)."""
        return re.sub(r"fmi[23]", "fmi*", self.when)


def table_rows() -> list[Row]:
    rows, version = [], None
    for line in DOC.read_text().splitlines():
        if line.startswith("## FMI "):
            version = int(line[len("## FMI "):][0])
        elif version and line.startswith("| ") and not line.startswith(("| Function", "|---")):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            functions, when, status, message = cells
            names = tuple(re.findall(r"`(fmi\w+)`", functions))
            pattern = None
            if message.startswith("`"):
                parts = re.split(r"<[^>]*>", message.strip("`"))
                pattern = ".+?".join(re.escape(p) for p in parts)
            rows.append(Row(version, () if functions == "any instance function" else names,
                            when, status, pattern))
    return rows


ROWS = table_rows()


def exported(built, version: int, tmp_path: Path) -> set[str]:
    role = "controller"
    with zipfile.ZipFile(built[role]) as z:
        z.extractall(tmp_path)
    binary = next((tmp_path / "binaries" / PLATFORM_FOLDER[version]).glob("SDMRAC*.so"))
    return exported_functions(binary)


@pytest.mark.parametrize("version", [2, 3])
def test_the_table_names_every_function_the_fmus_export_and_no_other(fmus, fmus3, version, tmp_path):
    named = {f for row in ROWS if row.version == version for f in row.functions}
    assert named == exported(fmus if version == 2 else fmus3, version, tmp_path)


def test_every_row_is_driven_and_every_scenario_has_a_row():
    keys = {row.key for row in ROWS}
    assert keys - set(SCENARIOS) - set(NOT_DRIVEN) == set()
    assert set(SCENARIOS) - keys == set()


# ---------------------------------------------------------------- a laboratory of instances
class Lab:
    """Instances of one FMI version in a chosen mode, and raw calls of their C functions."""

    def __init__(self, built, version: int, tmp_path: Path) -> None:
        self.built, self.version, self.tmp = built, version, tmp_path
        self.open: list[Driven] = []

    def instance(self, mode: str = "simulating", role: str = "controller",
                 parameters: dict | None = None) -> Driven:
        f = Driven(self.built[role], role, {"mode": "mrac"} if role == "controller" and parameters is None
                   else (parameters or {}), initialize=False)
        self.open.append(f)
        if mode != "instantiated":
            self.enter(f)
        if mode in ("simulating", "terminated"):
            f.fmu.exitInitializationMode()
        if mode == "terminated":
            f.fmu.terminate()
        return f

    def enter(self, f: Driven, start: float = 0.0):
        return f.fmu.enterInitializationMode(startTime=start) if self.version == 3 \
            else f.fmu.enterInitializationMode()

    def raw(self, f: Driven, name: str, *args) -> tuple[str, list[str]]:
        """``name(instance, *args)`` straight to the C function; its status and new messages."""
        before = len(f.messages)
        status = f.fmu._functions[name](f.fmu.component, *args)
        return STATUS[status], [m[2] for m in f.messages[before:]]

    def fmpy(self, f: Driven, call, *args, **kwargs) -> tuple[str, list[str]]:
        before = len(f.messages)
        return f.status_of(call, *args, **kwargs), [m[2] for m in f.messages[before:]]

    def zeros(self, name: str, f: Driven) -> list:
        """Null or zero for every argument of ``name`` after the instance."""
        return [t() for t in f.fmu._functions[name].argtypes[1:]]

    def vr_of(self, f: Driven, name: str) -> int:
        return f.vars[name].valueReference

    def close(self) -> None:
        for f in self.open:
            try:
                f.fmu.freeInstance()
            except Exception:  # noqa: BLE001 - some are freed by the scenario
                pass


def vrs(*values: int):
    return (ctypes.c_uint32 * len(values))(*values)


def one(ctype, value=0):
    return (ctype * 1)(value)


def type_of(name: str) -> str:
    """The FMI type a get/set function is for: fmi2GetReal -> Real."""
    return re.sub(r"^fmi[23](Get|Set)", "", name)


C_TYPE = {"Real": ctypes.c_double, "Float64": ctypes.c_double, "Float32": ctypes.c_float,
          "Integer": ctypes.c_int32, "Int32": ctypes.c_int32, "Int8": ctypes.c_int8,
          "UInt8": ctypes.c_uint8, "Int16": ctypes.c_int16, "UInt16": ctypes.c_uint16,
          "UInt32": ctypes.c_uint32, "Int64": ctypes.c_int64, "UInt64": ctypes.c_uint64,
          "Boolean": ctypes.c_int32, "String": ctypes.c_char_p, "Clock": ctypes.c_bool}


def get_or_set(lab: Lab, f: Driven, name: str, vr: int, n_values: int | None = None):
    """One get or set of ``name``'s type at ``vr`` (FMI 3.0: with ``n_values`` values)."""
    type_ = type_of(name)
    ctype = ctypes.c_bool if lab.version == 3 and type_ == "Boolean" else C_TYPE[type_]
    values = (ctype * 2)(*([b"x", b"x"] if type_ == "String" else [1, 1]))
    if lab.version == 2:
        return lab.raw(f, name, vrs(vr), 1, values)
    return lab.raw(f, name, vrs(vr), 1, values, 1 if n_values is None else n_values)


def other_type_vr(f: Driven, type_: str) -> int:
    return next(v.valueReference for v in f.md.modelVariables if v.type != type_)


# ---------------------------------------------------------------- the scenarios, by row
def s_foreign_handle(lab, names):
    f = lab.instance()
    results = []
    for name, func in f.fmu._functions.items():
        types = func.argtypes or []
        if not types or "Instantiate" in name or name in ("fmi2GetVersion", "fmi3GetVersion",
                                                          "fmi2GetTypesPlatform"):
            continue
        for handle in (None, ctypes.c_void_p(0x1234)):
            status = func(handle, *[t() for t in types[1:]])
            if name.endswith("FreeInstance"):
                continue  # ignored: returns nothing
            results.append((STATUS[status], []))
    return results


def s_null_pointer(lab, names):
    f, v = lab.instance(), lab.version
    get = "fmi2GetReal" if v == 2 else "fmi3GetFloat64"
    state = "fmi2GetFMUstate" if v == 2 else "fmi3GetFMUState"
    calls = [lab.raw(f, get, None, 1, (ctypes.c_double * 1)(), *([1] if v == 3 else [])),
             lab.raw(f, get, vrs(0), 1, None, *([1] if v == 3 else [])),
             lab.raw(f, state, None),
             lab.raw(f, f"fmi{v}SetDebugLogging", True, 1, None)]
    if v == 3:
        calls.append(lab.raw(f, "fmi3DoStep", 0.0, H, True, None, None, None, None))
    return calls


def s_model_exchange(lab, names):
    f = lab.instance("instantiated")
    before = len(f.messages)
    handle = f.fmu._functions["fmi2Instantiate"](b"me", 0, f.md.guid.encode(),
                                                 f"file://{f.dir}/resources".encode(),
                                                 ctypes.byref(f.callbacks), False, True)
    return [("NULL" if not handle else "ok", [m[2] for m in f.messages[before:]])]


def s_no_python(lab, names):
    native_hosts.require()
    done = subprocess.run([str(native_hosts.fmusim()), "--interface-type", "cs", "--stop-time", "0.1",
                           "--output-file", str(lab.tmp / "out.csv"), str(lab.built["command"])],
                          env=native_hosts.clean_env(**{PYTHON_VARIABLE: "/bin/false"}),
                          capture_output=True, text=True, timeout=300)
    assert done.returncode > 0
    return [("NULL", done.stdout.splitlines())]


def s_event_mode(lab, names):
    from fmpy.fmi3 import FMU3Slave

    f = lab.instance("instantiated")
    messages = []
    other = FMU3Slave(guid=f.md.guid, unzipDirectory=f.dir,
                      modelIdentifier=f.md.coSimulation.modelIdentifier, instanceName="events")
    try:
        other.instantiate(eventModeUsed=True,
                          logMessage=lambda env, status, cat, msg: messages.append(msg.decode()))
    except Exception:  # noqa: BLE001 - fmpy raises on the NULL instance
        return [("NULL", messages)]
    return [("ok", messages)]


def s_other_instantiation(lab, names):
    from fmpy.fmi3 import fmi3LogMessageCallback

    f = lab.instance("instantiated")
    results = []
    for name in names:
        messages = []
        callback = fmi3LogMessageCallback(lambda env, status, cat, msg: messages.append(msg.decode()))
        func = f.fmu._functions[name]
        args = [b"x", f.md.guid.encode(), f"{f.dir}/resources/".encode(), False, True, None, callback]
        args += [t() for t in func.argtypes[len(args):]]
        results.append(("NULL" if not func(*args) else "ok", messages))
    return results


def s_setup_in_initialization(lab, names):
    f = lab.instance("initialization")
    return [lab.fmpy(f, f.fmu.setupExperiment, startTime=1.0)]


def s_start_not_finite(lab, names):
    f = lab.instance("instantiated")
    if lab.version == 2:
        return [lab.fmpy(f, f.fmu.setupExperiment, startTime=math.nan)]
    return [lab.fmpy(f, f.fmu.enterInitializationMode, startTime=math.nan)]


def s_enter_twice(lab, names):
    f = lab.instance("initialization")
    return [lab.fmpy(f, lab.enter, f)]


def s_exit_not_in_initialization(lab, names):
    f = lab.instance("instantiated")
    return [lab.fmpy(f, f.fmu.exitInitializationMode)]


def s_parameter_out_of_range(lab, names):
    f = lab.instance("initialization", parameters={"mode": "mrac", "Gamma": 0.0})
    exit_ = lab.fmpy(f, f.fmu.exitInitializationMode)
    assert f.try_step(0.0, H) == "discard"
    return [exit_]


def s_unknown_vr(lab, names):
    f = lab.instance()
    return [get_or_set(lab, f, name, 9999) for name in names]


def s_other_type_vr(lab, names):
    f = lab.instance()
    results = []
    for name in names:
        results.append(get_or_set(lab, f, name, other_type_vr(f, type_of(name))))
    return results


def s_n_values(lab, names):
    f = lab.instance()
    results = []
    for name in names:
        vr = next(v.valueReference for v in f.md.modelVariables if v.type == type_of(name)) \
            if any(v.type == type_of(name) for v in f.md.modelVariables) else 0
        results.append(get_or_set(lab, f, name, vr, n_values=2))
    return results


def s_set_time(lab, names):
    f = lab.instance()
    return [get_or_set(lab, f, "fmi3SetFloat64", lab.vr_of(f, "time"))]


OUTPUT = {"Real": "delta_a", "Float64": "delta_a", "Integer": "n_weights", "Int32": "n_weights"}
FIXED = {"Real": ("omega_n", 3.0), "Float64": ("omega_n", 3.0), "Integer": ("seed", 3),
         "Int32": ("seed", 3), "String": ("mode", "dmrac")}
INPUT_OR_PARAMETER = {"Real": ("phi", 0.1), "Float64": ("phi", 0.1), "Integer": ("seed", 3),
                      "Int32": ("seed", 3), "String": ("mode", "mrac")}


def s_set_output(lab, names):
    f = lab.instance()
    return [get_or_set(lab, f, name, lab.vr_of(f, OUTPUT[type_of(name)])) for name in names]


def s_set_fixed(lab, names):
    f = lab.instance()
    return [lab.fmpy(f, f.set, **dict([FIXED[type_of(name)]])) for name in names]


def s_set_tunable(lab, names):
    f = lab.instance()
    return [lab.fmpy(f, f.set, Gamma=-5.0)]


def s_set_terminated(lab, names):
    f = lab.instance("terminated")
    return [lab.fmpy(f, f.set, **dict([INPUT_OR_PARAMETER[type_of(name)]])) for name in names]


def s_null_string(lab, names):
    f = lab.instance()
    values = (ctypes.c_char_p * 1)(None)
    extra = [1] if lab.version == 3 else []
    return [lab.raw(f, names[0], vrs(lab.vr_of(f, "mode")), 1, values, *extra)]


def s_absent_type(lab, names):
    f = lab.instance()
    results = []
    for name in names:
        func = f.fmu._functions[name]
        args = [vrs(0), 1] + [t() for t in func.argtypes[3:]]
        results.append(lab.raw(f, name, *args))
        assert lab.raw(f, name, vrs(0), 0, *[t() for t in func.argtypes[3:]])[0] == "ok"  # none asked
    return results


def s_step_not_simulating(lab, names):
    return [lab.fmpy(f, f.step, 0.0, H) for f in (lab.instance("instantiated"), lab.instance("terminated"))]


def s_step_off_clock(lab, names):
    f = lab.instance()
    return [lab.fmpy(f, f.step, t, H) for t in (5 * H, -H, math.nan)]


def s_step_size(lab, names):
    f = lab.instance()
    return [lab.fmpy(f, f.step, 0.0, h) for h in (0.0, -H, 1e9, math.nan)]


def s_input_not_finite(lab, names):
    f = lab.instance()
    f.set(phi=math.nan)
    return [lab.fmpy(f, f.step, 0.0, H)]


def s_initialization_failed(lab, names):
    f = lab.instance("initialization", parameters={"mode": "mrac", "Gamma": 0.0})
    f.status_of(f.fmu.exitInitializationMode)
    return [lab.fmpy(f, f.step, 0.0, H)]


def s_validity_bound(lab, names):
    f = lab.instance(role="plant", parameters={"delta_a": 1e5})
    results = [("ok", [])]
    for k in range(100):
        status = lab.fmpy(f, f.step, k * H, H)
        if status[0] != "ok":
            results = [status]
            break
    overflows = lab.instance(role="plant", parameters={"U_bump": -50.0})
    return results + [lab.fmpy(overflows, overflows.step, 0.0, 10.0)]


def s_step_too_small(lab, names):
    results = []
    for role, parameters in (("plant", {"delta_a_delay": 0.05}), ("controller", {"mode": "mrac"})):
        f = lab.instance(role=role, parameters=parameters)
        f.step(0.0, H)
        results.append(lab.fmpy(f, f.step, H, 1e-30))  # H + 1e-30 == H
    return results


def s_applied_never_set(lab, names):
    f = lab.instance(parameters={"mode": "mrac", "hedging": "measured"})
    return [lab.fmpy(f, f.step, 0.0, H)]


def s_terminate_twice(lab, names):
    f = lab.instance("terminated")
    return [lab.fmpy(f, f.fmu.terminate), lab.fmpy(lab.instance("instantiated"), lab.open[-1].fmu.terminate)]


def s_save_fails(lab, names):
    pytest.importorskip("torch", reason="saving a network needs torch (pip install torch==2.13.0)")
    folder = lab.tmp / "weights"
    folder.mkdir()
    f = lab.instance(parameters={"mode": "dmrac", "hidden_sizes": "8", "features": 4,
                                 "save_weights_file": str(folder / "net.pt")})
    shutil.rmtree(folder)
    return [lab.fmpy(f, f.fmu.terminate)]


def state_functions(lab, f, name, state):
    """A call of state function ``name`` on the state pointer ``state`` (a c_void_p)."""
    if name.endswith("FreeFMUstate") or name.endswith("FreeFMUState"):
        return lab.raw(f, name, ctypes.byref(state))
    if "SerializedFMU" in name:
        return lab.raw(f, name, state, ctypes.byref(ctypes.c_size_t()))
    if "SerializeFMU" in name:
        return lab.raw(f, name, state, byte_array(f, name, 10), 10)
    return lab.raw(f, name, state)


def byte_array(f: Driven, name: str, n: int):
    """An array of ``n`` bytes of the type ``name`` takes (fmi2Byte is char, fmi3Byte uint8)."""
    return (f.fmu._functions[name].argtypes[2]._type_ * n)()


def take_state(lab, f) -> ctypes.c_void_p:
    state = ctypes.c_void_p()
    status, _ = lab.raw(f, f"fmi{lab.version}Get{'FMUstate' if lab.version == 2 else 'FMUState'}",
                        ctypes.byref(state))
    assert status == "ok" and state.value
    return state


def s_state_not_live(lab, names):
    f, other = lab.instance(), lab.instance(role="plant")
    results = []
    for name in names:
        freed = take_state(lab, f)
        copy = ctypes.c_void_p(freed.value)
        assert state_functions(lab, f, f"fmi{lab.version}Free{'FMUstate' if lab.version == 2 else 'FMUState'}",
                               freed)[0] == "ok"
        results.append(state_functions(lab, f, name, copy))           # freed
        results.append(state_functions(lab, f, name, take_state(lab, other)))  # another instance's
    return results


def s_state_itself(lab, names):
    f = lab.instance()
    state = take_state(lab, f)
    result = lab.raw(f, names[0], ctypes.cast(state, ctypes.POINTER(ctypes.c_void_p)))  # the state
    # itself where a pointer to it is due
    assert lab.raw(f, names[0].replace("Free", "Set"), state)[0] == "error"  # it is gone
    return [result]


def s_serialize_too_small(lab, names):
    f = lab.instance()
    state = take_state(lab, f)
    return [lab.raw(f, names[0], state, byte_array(f, names[0], 10), 10)]


def s_foreign_bytes(lab, names):
    from fmu_common.state_codec import decode_state, encode_state

    f = lab.instance()
    corrupt = decode_state(f.serialize(f.get_state()))
    corrupt["time"] = "0"  # well-formed, of the wrong type
    return [lab.fmpy(f, f.deserialize, blob)
            for blob in (b"", b'{"a":1}', bytes(range(256)), encode_state(corrupt))]


def s_pythonfmu_error(lab, names):
    f = lab.instance()
    results = []
    for name in names:
        args = lab.zeros(name, f)
        if name == "fmi2GetStatus":
            args = [0, ctypes.byref(ctypes.c_int())]
        results.append(lab.raw(f, name, *args))
    return results


def s_status_kind(lab, names):
    f = lab.instance()
    value = {"fmi2GetRealStatus": ctypes.c_double(), "fmi2GetBooleanStatus": ctypes.c_int(),
             "fmi2GetIntegerStatus": ctypes.c_int(), "fmi2GetStringStatus": ctypes.c_char_p()}
    return [lab.raw(f, name, 0, ctypes.byref(value[name])) for name in names]


def s_not_available(lab, names):
    f = lab.instance()
    return [lab.raw(f, name, *lab.zeros(name, f)) for name in names]


def s_never(lab, names):
    f = lab.instance()
    v = lab.version
    assert f.fmu._functions[f"fmi{v}GetVersion"]() == (b"2.0" if v == 2 else b"3.0")
    if v == 2:
        assert f.fmu._functions["fmi2GetTypesPlatform"]() == b"default"
    results = [lab.raw(f, f"fmi{v}SetDebugLogging", True, 0, None), lab.raw(f, f"fmi{v}Reset")]
    f.fmu._functions[f"fmi{v}FreeInstance"](None)  # ignored
    f.fmu.freeInstance()  # (fmpy unloads the library after it)
    lab.open.remove(f)
    return results


# The loader's own refusals, each in a driver process (a regression would crash the host).
def driver_results(lab, calls, role="controller", hide=()) -> list:
    run = run_calls([lab.built[role]], calls, hide=hide)
    assert run.ending == "done", (run.ending, run.stderr)
    return run.results


def s_instance_name(lab, names):
    return driver_results(lab, [["instantiate", {"name": None}],
                                ["instantiate", {"name": {"hex": "6e61ff6d65"}}]])


def s_wrong_token(lab, names):
    return driver_results(lab, [["instantiate", {"token": None}],
                                ["instantiate", {"token": "{00000000-0000-0000-0000-000000000000}"}]])


def s_no_folder(lab, names):
    missing = lab.tmp / "no such folder"
    locations = [None, str(missing)] if lab.version == 3 else \
        [None, "http://example.org/resources", f"uri:{missing}", f"file://otherhost{missing}"]
    return driver_results(lab, [["instantiate", {"location": location}] for location in locations])


def s_other_resources(lab, names):
    other = Path(lab.built["plant"]).with_suffix("")
    with zipfile.ZipFile(lab.built["plant"]) as z:
        z.extractall(other)
    resources = other / "resources"
    location = f"{resources}/" if lab.version == 3 else f"uri:{resources}"
    return driver_results(lab, [["instantiate", {"location": location}]])


def s_missing_package(lab, names):
    return driver_results(lab, [["instantiate"]], hide=["scipy"])


def s_reserved_reference(lab, names):
    calls = [["instantiate"], ["setup", 0.0], ["enter", 0.0]] if lab.version == 2 else \
        [["instantiate"], ["enter", 0.0]]
    value = {"String": "x", "Boolean": 1}
    accesses = [["get", type_of(n), [0xFFFFFFF0]] if "Get" in n else
                ["set", type_of(n), [0xFFFFFFF0], [value.get(type_of(n), 123)]] for n in names]
    return driver_results(lab, calls + accesses)[len(calls):]


def s_not_utf8(lab, names):
    f = lab.instance("instantiated")
    string = next((v.valueReference for v in f.md.modelVariables if v.type == "String"), 9999)
    calls = [["instantiate"], ["set", "String", [string], [{"hex": "c3"}]],
             ["set", "String", [9999], [{"hex": "eda080"}]], ["gc"]]  # a truncated and a surrogate
    results = driver_results(lab, calls)
    assert results[-1] == (None, [])
    return results[1:3]


SCENARIOS = {
    "the handle is not a live instance of this FMU (NULL, freed, another FMU's); `fmi*FreeInstance` ignores it": s_foreign_handle,
    "an array or pointer argument the call reads or writes is NULL": s_null_pointer,
    "`fmuType` is `fmi*ModelExchange`": s_model_exchange,
    "no Python with numpy and scipy can be found or started": s_no_python,
    "`eventModeUsed` is true": s_event_mode,
    "always": s_not_available,
    "the FMU is not instantiated (initialization mode was entered)": s_setup_in_initialization,
    "the start time is not finite": s_start_not_finite,
    "the FMU is not instantiated (a second call)": s_enter_twice,
    "the FMU is not in initialization mode": s_exit_not_in_initialization,
    "a parameter is outside its range; every step is then Discard": s_parameter_out_of_range,
    "a value reference is no variable of this FMU": s_unknown_vr,
    "a value reference is a variable of another type": s_other_type_vr,
    "`nValues` is not `nValueReferences` (every variable is a scalar)": s_n_values,
    "the value reference is `time`, the independent variable": s_set_time,
    "the variable is an output": s_set_output,
    "the variable is a fixed parameter and the FMU has left initialization mode": s_set_fixed,
    "a tunable parameter (`Gamma`) is set outside its range": s_set_tunable,
    "the FMU is terminated": s_set_terminated,
    "a value is a NULL string": s_null_string,
    "any value reference (none asked for: OK)": s_absent_type,
    "the FMU is not simulating (before initialization, after terminate)": s_step_not_simulating,
    "the communication point is not the FMU's time (ahead, back, NaN)": s_step_off_clock,
    "the step size is not in (0, limit] (10 s for the controller and the plant, 1000 s for the command)": s_step_size,
    "an input is not finite or outside its range": s_input_not_finite,
    "initialization failed (a parameter out of range)": s_initialization_failed,
    "the plant's state would leave its validity bound, or overflows inside the step (the instance is unchanged)": s_validity_bound,
    "the step size is too small to move the clock (`t + h == t` in floating point; with an actuator delay the FMU would be stuck)": s_step_too_small,
    "the controller has `hedging = measured` and `delta_a_applied` was never set by an accepted set": s_applied_never_set,
    "the FMU is not simulating (a second call, before initialization)": s_terminate_twice,
    "the controller cannot save `save_weights_file`": s_save_fails,
    "the state is not a live state of this instance (freed, another instance's)": s_state_not_live,
    "the argument is the state itself, not a pointer to it (fmusim 0.0.39 does this)": s_state_itself,
    "the byte array is smaller than `fmi*SerializedFMUstateSize`": s_serialize_too_small,
    "the byte array is smaller than `fmi*SerializedFMUStateSize`": s_serialize_too_small,
    "the bytes are not a state of this FMU (another format, truncated, corrupt, another FMU, the other FMI version, another build), or a field of it is of the wrong type, range or shape": s_foreign_bytes,
    "always (not provided; pythonfmu's answer)": s_pythonfmu_error,
    "the kind is not `fmi*LastSuccessfulTime`": s_status_kind,
    "the kind is not `fmi*Terminated` (which is true after any Discard: pythonfmu's answer)": s_status_kind,
    "always (pythonfmu's answer)": s_status_kind,
    "always (after initialization the FMU is in step mode)": s_not_available,
    "never": s_never,
    "`instanceName` is NULL or not UTF-8": s_instance_name,
    "the GUID is NULL or not this FMU's": s_wrong_token,
    "the instantiationToken is NULL or not this FMU's": s_wrong_token,
    "`fmuResourceLocation` is NULL, not a file URI of this machine, or names no folder": s_no_folder,
    "`resourcePath` is NULL or names no folder": s_no_folder,
    "the folder is not this FMU's resources (another FMU's)": s_other_resources,
    "the FMU's Python code does not import in the host's Python (a package is missing)": s_missing_package,
    "a value reference is 4294967280 (0xFFFFFFF0), which the loader keeps for itself": s_reserved_reference,
    "a value is not UTF-8": s_not_utf8,
}
#: Rows whose "always" is the FMI 3.0 instantiation of another kind of FMU.
OTHER_INSTANTIATION = ("fmi3InstantiateModelExchange", "fmi3InstantiateScheduledExecution")


@pytest.mark.parametrize("row", [r for r in ROWS if r.key not in NOT_DRIVEN],
                         ids=lambda r: f"fmi{r.version}-{r.key[:60]}")
def test_each_row_of_the_table_is_what_the_fmus_do(fmus, fmus3, tmp_path, row):
    lab = Lab(fmus if row.version == 2 else fmus3, row.version, tmp_path)
    try:
        scenario = s_other_instantiation if row.functions == OTHER_INSTANTIATION else SCENARIOS[row.key]
        results = scenario(lab, row.functions)
    finally:
        lab.close()
    expected = {"Error": "error", "Discard": "discard", "OK": "ok", "NULL": "NULL", "—": "ok"}[row.status]
    assert results and all(status == expected for status, _ in results), results
    if row.message is not None:
        for status, messages in results:
            assert any(re.search(row.message, m) for m in messages), (row.message, messages)
