"""A refused FMI call changes nothing, and every refusal is Error or Discard with a message.

The minimal reproductions of what a call-sequence fuzzer found, driven through
the FMUs' raw C functions (``F`` below is an instance's function table), FMI
2.0 and 3.0.  See ``docs/fmi-statuses.md``.
"""
from __future__ import annotations

import ctypes

import pytest

from cosim.native_loader import loader_unavailable
from tests.fmi_driver import STATUS, Driven

pytestmark = pytest.mark.skipif(loader_unavailable() is not None, reason=str(loader_unavailable()))

H = 0.01
VERSIONS = ("fmi2", "fmi3")


def built(fmus, fmus3, version):
    return fmus if version == "fmi2" else fmus3


def raw_set(f: Driven, kind: str, values: dict) -> tuple[str, list[str]]:
    """One ``fmi*Set<kind>`` of every ``name: value`` (kind "Real" or "Integer"); the status and
    the messages it logged."""
    name = {"Real": "Float64", "Integer": "Int32"}[kind] if f.fmi3 else kind
    ctype = ctypes.c_double if kind == "Real" else ctypes.c_int32
    n = len(values)
    vrs = (ctypes.c_uint32 * n)(*(f.vars[k].valueReference for k in values))
    args = [f.fmu.component, vrs, n, (ctype * n)(*values.values())] + ([n] if f.fmi3 else [])
    before = len(f.messages)
    status = f.fmu._functions[f"fmi{3 if f.fmi3 else 2}Set{name}"](*args)
    return STATUS[status], [m[2] for m in f.messages[before:]]


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("simulating, kind, values, why", [
    (True, "Real", {"phi": 1.5, "delta_a": 9.0}, "delta_a is an output"),
    (True, "Real", {"phi": 1.5, "Gamma": -5.0}, "Gamma = -5.0 is out of range"),
    (True, "Real", {"Gamma": 50.0, "omega_n": 3.0}, "omega_n is a fixed parameter"),
    (False, "Real", {"omega_n": 3.0, "delta_a": 9.0}, "delta_a is an output"),
    (False, "Integer", {"seed": 3, "n_weights": 4}, "n_weights is an output"),
])
def test_a_refused_set_of_several_values_sets_none_of_them(fmus, fmus3, version, simulating, kind,
                                                           values, why):
    f = Driven(built(fmus, fmus3, version)["controller"], "c", {"mode": "mrac"}, initialize=False)
    if f.fmi3:
        f.fmu.enterInitializationMode(startTime=0.0)
    else:
        f.fmu.enterInitializationMode()
    if simulating:
        f.fmu.exitInitializationMode()
    before = f.get(*values)
    status, messages = raw_set(f, kind, values)
    assert status == "error"
    assert any(why in m and "nothing was set" in m for m in messages), messages
    assert f.get(*values) == before
    if not simulating:
        f.fmu.exitInitializationMode()
    f.step(0.0, H)  # the instance is usable, with the values it had
    assert f.get(*values)[0] == before[0]
    f.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_a_refused_set_of_the_applied_input_does_not_count_as_set(fmus, fmus3, version):
    f = Driven(built(fmus, fmus3, version)["controller"], "c", {"mode": "mrac", "hedging": "measured"})
    status, _ = raw_set(f, "Real", {"delta_a_applied": 9999.0, "delta_a": 0.0})
    assert status == "error"
    assert f.try_step(0.0, H) == "discard"
    assert "delta_a_applied was never set" in f.messages[-1][2]
    assert raw_set(f, "Real", {"delta_a_applied": 0.5})[0] == "ok"
    assert f.try_step(0.0, H) == "ok"
    f.close()


# ---------------------------------------------------------------- a state from outside
#: Runs in a subprocess (a state that is accepted can crash the host at its next call):
#: argv = FMU path, role.  Prints one JSON line per corruption: its name, the status of
#: fmi*DeSerializeFMUstate, its messages, and whether the instance still reads what it read.
_CORRUPT_STATES = r'''
import json, math, sys
from fmpy.fmi1 import FMICallException
from fmu_common.state_codec import decode_state, encode_state
from tests.fmi_driver import STATUS, Driven

path, role = sys.argv[1], sys.argv[2]
parameters = {"controller": {"mode": "sdmrac", "hidden_sizes": "8", "features": 4,
                             "train_interval": 0.02, "train_steps": 2},
              "plant": {"sensor_noise_phi": 0.01}, "command": {}}[role]
f = Driven(path, role, parameters)
for k in range(5):
    f.step(k * 0.01, 0.01)
blob = f.serialize(f.get_state())
names = [v.name for v in f.md.modelVariables if v.type in ("Real", "Float64") and v.name != "time"]
before = f.get(*names)

def corrupted(change):
    state = decode_state(blob)
    change(state)
    return encode_state(state)

def put(keys, value):
    def change(state):
        node = state
        for key in keys[:-1]:
            node = node[key]
        node[keys[-1]] = value
    return change

real = names[0]
string = next((v.name for v in f.md.modelVariables if v.type == "String"), None)
cases = {
    "start_time not a number": put(["start_time"], "0"),
    "time not finite": put(["time"], math.inf),
    "a Real value a str": put(["values", real], "1.5"),
    "a Real value a list": put(["values", real], [1.0]),
    "a Real value a dict": put(["values", real], {"a": 1}),
    "initialized not a bool": put(["initialized"], "yes"),
    "config_error not a str": put(["config_error"], 3),
    "phase none of FMI's": put(["phase"], "running"),
    "garbage in core": put(["core"], {"junk": [1, 2]}),
}
if string:
    cases["a String value an int"] = put(["values", string], 7)
    cases["a String value a list"] = put(["values", string], ["x"])
if role == "controller":
    cases["weights of another shape"] = put(["core", "controller", "W"], [0.0])
    cases["a buffer larger than p_max"] = put(["core", "controller", "learner", "buffer", "size"], 10**6)
    cases["the learner's counter a str"] = put(["core", "controller", "learner", "train_count"], "1")
    cases["applied_set not a bool"] = put(["core", "applied_set"], None)
if role == "plant":
    cases["7 weights"] = put(["core", "W"], [0.0] * 7)
    cases["a noise state without its generator"] = put(["core", "noise", "rng"], None)
    cases["an actuator history of strings"] = put(["core", "actuator", "history"], [["a", "b"]])
for name, change in cases.items():
    n = len(f.messages)
    try:
        f.deserialize(corrupted(change))
        status = "ok"
    except FMICallException as exc:
        status = STATUS[exc.status]
    print(json.dumps({"case": name, "status": status, "messages": [m[2] for m in f.messages[n:]],
                      "unchanged": f.get(*names) == before}), flush=True)
f.step(5 * 0.01, 0.01)
print(json.dumps({"case": "the instance steps on", "status": "ok", "messages": ["-"], "unchanged": True}))
'''


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("role", ["controller", "plant", "command"])
def test_a_corrupt_but_well_formed_state_is_refused_with_error_and_a_message(fmus, fmus3, version, role,
                                                                             tmp_path):
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    done = subprocess.run([sys.executable, "-c", _CORRUPT_STATES, str(built(fmus, fmus3, version)[role]),
                           role], capture_output=True, text=True, timeout=300, cwd=root,
                          env={**os.environ, "PYTHONPATH": os.pathsep.join(
                              [str(root), os.environ.get("PYTHONPATH", "")])})
    assert done.returncode == 0, done.stderr[-2000:]
    results = [json.loads(line) for line in done.stdout.splitlines()]
    assert results[-1]["case"] == "the instance steps on"
    for r in results[:-1]:
        assert r["status"] == "error" and r["unchanged"], r
        assert any("refused" in m for m in r["messages"]), r


# ---------------------------------------------------------------- steps
@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("role, parameters", [
    ("plant", {"delta_a_delay": 0.05, "delta_a": 0.3}),
    ("controller", {"mode": "mrac", "delta_a_delay": 0.05}),
])
def test_a_step_too_small_to_move_the_clock_is_discarded_and_the_instance_steps_on(
        fmus, fmus3, version, role, parameters):
    t0 = 1e6
    f = Driven(built(fmus, fmus3, version)[role], role, parameters, start_time=t0)
    names = [n for n in ("phi", "p", "delta_a_applied", "delta_a", "u_ad") if n in f.vars
             and f.vars[n].causality == "output"]
    before = f.get(*names)
    assert t0 + 1e-12 == t0
    assert f.try_step(t0, 1e-12) == "discard"
    assert "too small to move the clock" in f.messages[-1][2]
    assert f.get(*names) == before
    for k in range(10):  # not stuck
        assert f.try_step(t0 + k * H, H) == "ok"
    f.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_a_state_that_blows_up_inside_a_long_step_is_discarded(fmus, fmus3, version):
    f = Driven(built(fmus, fmus3, version)["plant"], "plant", {"U_bump": -50.0})
    before = f.get("phi", "p", "phi_true", "p_true")
    assert f.try_step(0.0, 10.0) == "discard"
    assert "leaves the model's validity bound" in f.messages[-1][2]
    assert f.get("phi", "p", "phi_true", "p_true") == before
    assert f.try_step(0.0, H) == "ok"
    f.close()


# ---------------------------------------------------------------- before initialization
@pytest.mark.parametrize("version", VERSIONS)
def test_a_plant_state_saved_before_initialization_with_sensor_noise_is_restored(fmus, fmus3, version):
    path = built(fmus, fmus3, version)["plant"]
    f = Driven(path, "plant", {"sensor_noise_phi": 0.01, "seed": 7}, initialize=False)
    saved = f.get_state()
    f.set(sensor_noise_phi=0.5)
    f.set_state(saved)  # raised before: the noise state did not match the noise parameters
    assert f.get("sensor_noise_phi") == [0.01]
    f.initialize()
    fresh = Driven(path, "fresh", {"sensor_noise_phi": 0.01, "seed": 7})
    for k in range(20):
        f.step(k * H, H)
        fresh.step(k * H, H)
        assert f.get("phi", "p") == fresh.get("phi", "p")
    f.close()
    fresh.close()


def enter(f: Driven) -> None:
    if f.fmi3:
        f.fmu.enterInitializationMode(startTime=f.start_time)
    else:
        f.fmu.enterInitializationMode()


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("mode", ["mrac", "sdmrac"])
def test_controller_outputs_in_initialization_mode_equal_those_after_exit(fmus, fmus3, version, mode):
    import math

    parameters = {"mode": mode} if mode == "mrac" else {"mode": mode, "hidden_sizes": "8", "features": 4}
    path = built(fmus, fmus3, version)["controller"]
    outputs = [v.name for v in Driven(path, "md", parameters, initialize=False).md.modelVariables
               if v.causality == "output"]
    f = Driven(path, "c", parameters, initialize=False)
    enter(f)
    f.set(phi=math.radians(1.0), p=math.radians(1.0), r=0.0)
    during = f.get(*outputs)
    f.fmu.exitInitializationMode()
    after = f.get(*outputs)
    assert during == after
    assert during[outputs.index("delta_a")] != 0.0
    f.set(phi=0.2)  # and they follow the inputs
    assert f.get("delta_a") != [during[outputs.index("delta_a")]]
    # the core kept at exit is the one of a run that never read outputs before it: same numbers
    other = Driven(path, "other", parameters, initialize=False)
    enter(other)
    other.set(phi=math.radians(1.0), p=math.radians(1.0), r=0.0)
    other.fmu.exitInitializationMode()
    f.set(phi=math.radians(1.0))
    for k in range(30):
        f.step(k * H, H)
        other.step(k * H, H)
        assert f.get(*outputs) == other.get(*outputs)
    f.close()
    other.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_outputs_in_initialization_mode_follow_the_parameters(fmus, fmus3, version):
    fm = built(fmus, fmus3, version)
    plant = Driven(fm["plant"], "plant", initialize=False)
    enter(plant)
    plant.get("phi_true", "Delta")
    plant.set(phi0=0.5, W0=50.0)
    during = plant.get("phi_true", "Delta", "phi")
    assert during[0] == 0.5 and during[2] == 0.5
    plant.fmu.exitInitializationMode()
    assert plant.get("phi_true", "Delta", "phi") == during
    plant.close()
    command = Driven(fm["command"], "command", {"scenario": "paper"}, initialize=False)
    enter(command)
    first = command.get("r")
    command.set(scenario_start=-20.0)  # the paper's command has switched by t = 20 s
    during = command.get("r")
    assert during != first
    command.fmu.exitInitializationMode()
    assert command.get("r") == during
    command.close()


# ---------------------------------------------------------------- modelDescription
@pytest.mark.parametrize("version", VERSIONS)
def test_start_values_in_the_model_description_are_round_trip(fmus, fmus3, version):
    from fmpy import read_model_description

    from fmu_command.command_behaviour import VARIABLES as COMMAND
    from fmu_controller.controller_behaviour import VARIABLES as CONTROLLER
    from fmu_plant.plant_behaviour import VARIABLES as PLANT

    fm = built(fmus, fmus3, version)
    for role, variables in (("plant", PLANT), ("controller", CONTROLLER), ("command", COMMAND)):
        starts = {v.name: v.start for v in variables if v.type == "Real" and v.start is not None}
        md = {v.name: v for v in read_model_description(str(fm[role])).modelVariables}
        for name, start in starts.items():
            assert float(md[name].start) == start, (role, name, md[name].start, start)
    assert any(len(repr(s)) > 17 for s in (v.start for v in PLANT if v.type == "Real"))  # phi0


@pytest.mark.parametrize("role", ["controller", "plant", "command"])
def test_the_loaders_start_time_reference_is_no_string_integer_or_boolean(fmus3, role):
    """0xFFFFFFF0 carries the FMI 3.0 start time from the loader as a Float64; as another
    type it is no variable (this was Fatal for a String: "must be real number, not str")."""
    f = Driven(fmus3[role], role, {}, initialize=False)
    f.fmu.enterInitializationMode(startTime=0.0)
    vr = (ctypes.c_uint32 * 1)(0xFFFFFFF0)
    for name, values in (("fmi3SetString", (ctypes.c_char_p * 1)(b"x")),
                         ("fmi3SetInt32", (ctypes.c_int32 * 1)(-7)),
                         ("fmi3SetBoolean", (ctypes.c_bool * 1)(True))):
        before = len(f.messages)
        status = STATUS[f.fmu._functions[name](f.fmu.component, vr, 1, values, 1)]
        assert status == "error", name
        assert any("4294967280" in m[2] and "nothing was set" in m[2] for m in f.messages[before:])
    f.fmu.exitInitializationMode()
    assert f.try_step(0.0, H) == "ok"  # the clock was not moved
    f.close()


def test_a_value_of_the_wrong_type_is_refused_in_process_with_nothing_set():
    """What the C interface cannot send (its values are typed) but a Python host of the slave
    class could: a str for a Real, a float for an Integer; refused whole, never raised."""
    from fmu_controller.controller_fmu import SDMRACController

    c = SDMRACController(instance_name="c")
    logged = []
    c.log = lambda message, *args, **kwargs: logged.append(message)
    vr = {v.name: i for i, v in enumerate(c.VARIABLES)}
    assert c._set([vr["phi"], vr["p"]], [0.1, 0.2], "Real", "fmi2SetReal")
    assert not c._set([vr["phi"], vr["p"]], [0.5, "x"], "Real", "fmi2SetReal")
    assert "p = 'x' is not of type Real; nothing was set" in logged[-1]
    assert not c._set([vr["seed"], vr["features"]], [1, 2.5], "Integer", "fmi2SetInteger")
    assert not c._write("weights_file", 3, "setting weights_file")  # a path stays a String
    assert (c.values["phi"], c.values["p"], c.values["seed"], c.values["weights_file"]) == (0.1, 0.2, 0, "")
