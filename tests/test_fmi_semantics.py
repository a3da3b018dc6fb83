"""What a host can rely on, for every FMU, FMI 2.0 and 3.0, through fmpy and through a native host.

* A wrong value reference (unknown, or of another type) in any get or set of any type is Error
  with a message naming the reference, the function and the type, every time; the instance
  carries on exactly as without it.
* Every refusal is an Error status: bytes that are not a state of the FMU (at deserialization),
  a fixed parameter after initialisation, a tunable one out of range, setting an output.
* The FMI state machine: calls out of order are Error.  The clock is the host's: a
  communication point that is not the FMU's time is Discard, with a message.

The native host is ``tests/native/fmil_probe.c`` on FMI Library, started with an empty
environment and debug logging off (errors reach its logger all the same).  The statuses come
from the FMUs' native loader, so everything here needs it.
"""
from __future__ import annotations

import math
import random

import numpy as np
import pytest
from fmpy import read_model_description

from cosim.names import CHOICES
from cosim.native_loader import loader_unavailable
from tests import native_hosts
from tests.fmi_driver import Driven

pytestmark = pytest.mark.skipif(loader_unavailable() is not None, reason=str(loader_unavailable()))

ROLES = ("controller", "plant", "command")
#: Parameters and inputs of each FMU, set before initialization.
SETUP = {"controller": {"mode": "mrac", "phi": 0.1, "p": -0.05, "r": 1.0},
         "plant": {"delta_a": 0.2}, "command": {"scenario": "paper"}}
H = 0.01
N_STEPS = 150
WRONG_CALLS = 1000
#: Types a host can get and set, by FMI version.
TYPES = {2: ("Real", "Integer", "Boolean", "String"), 3: ("Float64", "Int32", "Boolean", "String")}
#: FMI 3.0 types the FMUs have no variable of.
ABSENT3 = ("Float32", "Int8", "UInt8", "Int16", "UInt16", "UInt32", "Int64", "UInt64")
UNKNOWN_VRS = (9999, 2 ** 31, 2 ** 32 - 1)
VALUE = {"Real": 1.5, "Float64": 1.5, "Float32": 1.5, "Integer": 1, "Boolean": True, "String": "x",
         **{t: 1 for t in ABSENT3[1:] + ("Int32",)}}


def built(fmus, fmus3, version: int):
    return fmus if version == 2 else fmus3


def wrong_calls(path, version: int) -> list[tuple[str, str, int]]:
    """``(get|set, type, value reference)`` for every get and set of every type, with each
    unknown reference and one of a variable of another type."""
    md = read_model_description(str(path))
    other_type = {t: next(v.valueReference for v in md.modelVariables if v.type != t)
                  for t in TYPES[version]}
    calls = []
    for op in ("get", "set"):
        for type_ in TYPES[version]:
            calls += [(op, type_, vr) for vr in (*UNKNOWN_VRS, other_type[type_])]
        if version == 3:
            calls += [(op, type_, 0) for type_ in ABSENT3]
    return calls


def names_the_call(text: str, version: int, op: str, type_: str, vr: int) -> bool:
    return (text.startswith(f"fmi{version}{op.capitalize()}{type_}: ")
            and f"value reference {vr}" in text and type_ in text.split(":", 1)[1])


def outputs(path) -> list[str]:
    return [v.name for v in read_model_description(str(path)).modelVariables
            if v.causality == "output" and v.type in ("Real", "Float64")]


def run(f: Driven, names: list[str], t0: float = 0.0) -> np.ndarray:
    """The outputs before the first step and after each of ``N_STEPS`` steps of ``H`` from ``t0``."""
    rows = [f.get(*names)]
    for k in range(N_STEPS):
        assert f.try_step(t0 + k * H, H) == "ok"
        rows.append(f.get(*names))
    return np.array(rows)


def fmpy_call(f: Driven, op: str, type_: str, vr: int):
    """The fmpy call of one get or set of ``type_`` at ``vr``, for :meth:`Driven.status_of`."""
    if op == "get":
        return getattr(f.fmu, f"get{type_}"), [vr]
    return getattr(f.fmu, f"set{type_}"), [vr], [VALUE[type_]]


@pytest.fixture(scope="module")
def probe(tmp_path_factory):
    native_hosts.require()
    return native_hosts.compile_fmil_probe(tmp_path_factory.mktemp("probe"))


def host_value(name: str, value):
    """``value`` of ``name`` as a native host sets it: a choice by its Integer code."""
    choice = CHOICES.get(name)
    return choice.code_of(value) if choice is not None and isinstance(value, str) else value


def host_sets(role: str) -> list[str]:
    """The probe's commands that set :data:`SETUP` of ``role``."""
    return [f"set {k} {host_value(k, v)}" for k, v in SETUP[role].items()]


def probe_start(role: str, start: float = 0.0) -> list[str]:
    """Instantiate (logging off), set up and initialise ``role`` with :data:`SETUP`."""
    return ["instantiate 0", f"setup {start!r}", *host_sets(role), f"enter {start!r}", "exit"]


def read_run(path) -> np.ndarray:
    table = native_hosts.read_csv(path)
    return np.column_stack([table[n] for n in table.dtype.names])


# ---------------------------------------------------------------- wrong value references
@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("role", ROLES)
def test_wrong_value_references_are_errors_every_time_and_change_nothing_in_fmpy(
        fmus, fmus3, version, role):
    path = built(fmus, fmus3, version)[role]
    calls = wrong_calls(path, version)
    hit, clean = Driven(path, "hit", SETUP[role]), Driven(path, "clean", SETUP[role])
    for i in range(WRONG_CALLS):
        op, type_, vr = calls[i % len(calls)]
        assert hit.status_of(*fmpy_call(hit, op, type_, vr)) == "error", (op, type_, vr)
        status, category, text = hit.messages[-1]
        assert (status, category) == ("error", "logStatusError") and names_the_call(
            text, version, op, type_, vr), text
    assert [m[0] for m in hit.messages].count("error") == WRONG_CALLS
    names = outputs(path)
    assert np.array_equal(run(hit, names), run(clean, names))  # bit for bit
    hit.close()
    clean.close()


@pytest.mark.slow  # a native host
@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("role", ROLES)
def test_wrong_value_references_are_errors_every_time_and_change_nothing_in_a_native_host(
        probe, fmus, fmus3, version, role, tmp_path):
    path = built(fmus, fmus3, version)[role]
    calls = wrong_calls(path, version) + ([(op, t, 3) for op in ("get", "set") for t in ("Binary", "Clock")]
                                          if version == 3 else [])
    counts = [WRONG_CALLS // len(calls) + (i < WRONG_CALLS % len(calls)) for i in range(len(calls))]
    wrong = [f"repeat {n} raw {op} {t} {vr} {VALUE.get(t, 1)}" for n, (op, t, vr) in zip(counts, calls)]
    normal_run = [f"run 0 {H} {N_STEPS} {tmp_path / 'hit.csv'}", "terminate", "free"]
    clean_run = [f"run 0 {H} {N_STEPS} {tmp_path / 'clean.csv'}", "terminate", "free"]
    script = probe_start(role) + wrong + normal_run + probe_start(role) + clean_run
    done = native_hosts.run_probe(probe, path, script)
    assert sum(counts) == WRONG_CALLS
    for call, n, (op, type_, vr) in zip(done[len(probe_start(role)):], counts, calls):
        assert call.status == f"ok=0 warning=0 discard=0 error={n} fatal=0", call
        assert len(call.logs) == n and all(names_the_call(log.rpartition("] ")[2], version, op, type_, vr)
                                           for log in call.logs), call.logs[:1]
    assert all(c.status == "ok" for c in done if not c.command.startswith("repeat"))
    assert np.array_equal(read_run(tmp_path / "hit.csv"), read_run(tmp_path / "clean.csv"))


# ---------------------------------------------------------------- refusals are statuses
def state_blobs(built_fmus, other_version_fmus) -> dict[str, bytes]:
    """Bytes that are not a state of the controller FMU, and one that is (``"good"``)."""
    ctrl = Driven(built_fmus["controller"], "donor", SETUP["controller"])
    plant = Driven(built_fmus["plant"], "plant", {})
    other = Driven(other_version_fmus["controller"], "other", SETUP["controller"])
    good = ctrl.serialize(ctrl.get_state())
    blobs = {"good": good, "random": random.Random(1).randbytes(300), "truncated": good[: len(good) // 2],
             "empty": b"", "json": b'{"a":1}', "plant state": plant.serialize(plant.get_state()),
             "other FMI version": other.serialize(other.get_state())}
    for f in (ctrl, plant, other):
        f.close()
    return blobs


REFUSED_SETS = [  # (variable, value, what the message says)
    ("seed", 3, "seed is a fixed parameter; it cannot be changed after initialization"),
    ("mode", "dmrac", "mode is a fixed parameter"),
    ("omega_n", 3.0, "omega_n is a fixed parameter"),
    ("Gamma", -5.0, "Gamma = -5.0 is out of range; valid range [1e-09, 1e+06]; the previous value 10.0 is kept"),
    ("delta_a", 1.0, "delta_a is an output; it cannot be set"),
]


@pytest.mark.parametrize("version", [2, 3])
def test_every_refusal_is_an_error_status_and_the_instance_carries_on_in_fmpy(fmus, fmus3, version):
    mine, other = (fmus, fmus3) if version == 2 else (fmus3, fmus)
    blobs = state_blobs(mine, other)
    ctrl = Driven(mine["controller"], "c", SETUP["controller"])
    for name, blob in blobs.items():
        if name != "good":
            assert ctrl.status_of(ctrl.deserialize, blob) == "error", name
            assert ctrl.messages[-1][:2] == ("error", "logStatusError")
            assert f"{len(blob)} bytes refused: " in ctrl.messages[-1][2], name
    assert "it is a state of WingRockPlant" in "".join(m[2] for m in ctrl.messages)
    for name, value, fragment in REFUSED_SETS:
        assert ctrl.try_set(**{name: value}) == "error", name
        assert ctrl.messages[-1][0] == "error" and fragment in ctrl.messages[-1][2], ctrl.messages[-1]
    assert ctrl.try_set(Gamma=10.0) == "ok"
    ctrl.set_state(ctrl.deserialize(blobs["good"]))  # a state of this FMU is taken
    names = outputs(mine["controller"])
    reference = Driven(mine["controller"], "ref", SETUP["controller"])
    assert np.array_equal(run(ctrl, names), run(reference, names))
    ctrl.close()
    reference.close()


@pytest.mark.slow  # a native host
@pytest.mark.parametrize("version", [2, 3])
def test_every_refusal_is_an_error_status_and_the_instance_carries_on_in_a_native_host(
        probe, fmus, fmus3, version, tmp_path):
    mine, other = (fmus, fmus3) if version == 2 else (fmus3, fmus)
    files = {}
    for name, blob in state_blobs(mine, other).items():
        files[name] = tmp_path / f"{name.replace(' ', '-')}.state"
        files[name].write_bytes(blob)
    refusals = [f"restore {f}" for name, f in files.items() if name != "good"]
    refusals += [f"set {name} {host_value(name, value)}" for name, value, _ in REFUSED_SETS]
    script = (probe_start("controller") + refusals + [f"restore {files['good']}", "set Gamma 10.0",
              f"run 0 {H} {N_STEPS} {tmp_path / 'after.csv'}", "terminate", "free"]
              + probe_start("controller") + [f"run 0 {H} {N_STEPS} {tmp_path / 'clean.csv'}"])
    done = {c.command: c for c in native_hosts.run_probe(probe, mine["controller"], script)}
    for command in refusals:
        assert done[command].status == "error" and len(done[command].logs) == 1, done[command]
    for name, _, fragment in REFUSED_SETS:
        assert fragment in done[next(c for c in refusals if c.startswith(f"set {name} "))].logs[0]
    assert "bytes refused: not an FMU state of this project" in done[f"restore {files['random']}"].logs[0]
    assert done[f"restore {files['good']}"].status == "ok"
    assert np.array_equal(read_run(tmp_path / "after.csv"), read_run(tmp_path / "clean.csv"))


# ---------------------------------------------------------------- state machine and clock
START = 100.0
OFF_CLOCK = [START + 5 * H, START - H, math.nan]  # ahead, back (after one step), NaN


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("role", ROLES)
def test_the_fmu_runs_on_the_hosts_clock_in_fmpy(fmus, fmus3, version, role):
    f = Driven(built(fmus, fmus3, version)[role], role, SETUP[role], start_time=START)
    assert f.try_step(0.0, H) == "discard"
    assert f.messages[-1][:2] == ("discard", "logStatusDiscard")
    assert f"DoStep at t = 0.0 s refused: the FMU is at t = {START!r} s" in f.messages[-1][2]
    assert f.try_step(START, H) == "ok"
    for t in OFF_CLOCK:
        assert f.try_step(t, H) == "discard" and f"the FMU is at t = {START + H!r} s" in f.messages[-1][2]
    t = START + H
    for _ in range(N_STEPS):  # a clock summed step by step lands within rounding of the FMU's
        assert f.try_step(t, H) == "ok"
        t += H
    f.close()


def out_of_order(f: Driven, version: int) -> dict[str, str]:
    """The statuses of the calls a host should not make, in an order that makes each one wrong."""
    fmu = f.fmu
    enter = (lambda: fmu.enterInitializationMode(startTime=0.0)) if version == 3 else fmu.enterInitializationMode
    enter_later = (lambda: fmu.enterInitializationMode(startTime=5.0)) if version == 3 else enter
    got = {"doStep before initialization": f.status_of(f.step, 0.0, H)}
    fmu_calls = [("first enterInitializationMode", enter),
                 ("second enterInitializationMode", enter_later)]  # its start time is not taken
    if version == 2:
        fmu_calls.append(("setupExperiment in initialization mode", lambda: fmu.setupExperiment(startTime=1.0)))
    fmu_calls += [("first exitInitializationMode", fmu.exitInitializationMode),
                  ("second exitInitializationMode", fmu.exitInitializationMode),
                  ("doStep", lambda: f.step(0.0, H)),
                  ("first terminate", fmu.terminate), ("second terminate", fmu.terminate),
                  ("doStep after terminate", lambda: f.step(H, H))]
    for name, call in fmu_calls:
        got[name] = f.status_of(call)
    return got


EXPECTED_ORDER = {"doStep before initialization": "error", "first enterInitializationMode": "ok",
                  "second enterInitializationMode": "error",
                  "setupExperiment in initialization mode": "error",
                  "first exitInitializationMode": "ok", "second exitInitializationMode": "error",
                  "doStep": "ok", "first terminate": "ok", "second terminate": "error",
                  "doStep after terminate": "error"}


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("role", ROLES)
def test_calls_out_of_order_are_errors_and_reset_starts_again_in_fmpy(fmus, fmus3, version, role):
    f = Driven(built(fmus, fmus3, version)[role], role, SETUP[role], initialize=False)
    expected = {k: v for k, v in EXPECTED_ORDER.items() if version == 2 or "setupExperiment" not in k}
    assert out_of_order(f, version) == expected
    refusals = [m for m in f.messages if m[0] == "error"]
    assert len(refusals) == list(expected.values()).count("error")
    assert all(m[2].startswith(f"fmi{version}") and " refused: the FMU is " in m[2] for m in refusals)
    name = next(iter(SETUP[role]))
    assert f.try_set(**{name: SETUP[role][name]}) == "error"  # nothing is set after terminate
    assert "refused: the FMU is terminated" in f.messages[-1][2]
    if version == 3:
        assert f.get("time") == [H]  # one step from the start time 0: the refused 5 s was not taken
    assert f.status_of(f.fmu.reset) == "ok"  # a fresh instance
    if version == 2:
        f.fmu.setupExperiment(startTime=0.0)
    f.set(**SETUP[role])
    f.initialize()
    assert f.init_status == "ok" and f.try_step(0.0, H) == "ok"
    f.close()


@pytest.mark.slow  # a native host
@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("role", ROLES)
def test_the_hosts_clock_and_fmis_state_machine_in_a_native_host(probe, fmus, fmus3, version, role):
    script = (["instantiate 0", "step 0 0.01", f"setup {START!r}",
               *host_sets(role), f"enter {START!r}",
               f"enter {START!r}", "setup 1.0", "exit", "exit", f"step 0 {H}", f"step {START!r} {H}",
               *(f"step {t!r} {H}" for t in OFF_CLOCK), f"step {START + H!r} {H}", "terminate",
               "terminate", f"step {START + 2 * H!r} {H}", "reset", "setup 0.0",
               *host_sets(role), "enter 0.0", "exit",
               f"step 0.0 {H}", "terminate", "free"])
    done = native_hosts.run_probe(probe, built(fmus, fmus3, version)[role], script)
    expected = ["ok", "error", "ok", *(["ok"] * len(SETUP[role])), "ok", "error",
                "error" if version == 2 else "ok",  # setup is FMI 2.0's only
                "ok", "error", "discard", "ok", "discard", "discard", "discard", "ok", "ok", "error",
                "error", "ok", "ok", *(["ok"] * len(SETUP[role])), "ok", "ok", "ok", "ok", "ok"]
    assert [c.status for c in done] == expected
    for call in done:
        if call.status == "error":  # logging is off: only the errors are logged, each once
            assert len(call.logs) == 1 and f"fmi{version}" in call.logs[0] and "refused" in call.logs[0]
        elif call.command.startswith("step"):
            assert call.logs == []


# ---------------------------------------------------------------- a run shifted in time
SHIFT = 100.0


def shifted_equals_unshifted(unshifted: np.ndarray, shifted: np.ndarray) -> None:
    """Every output of the shifted run within 1e-9 of the unshifted one, the time axis moved by
    :data:`SHIFT`, and the training rounds at the same rows (the same time after the start; an
    accepted round changes ``train_loss``).  The shifted run may record fewer columns (a native
    host that writes the Real outputs only)."""
    assert len(shifted) == len(unshifted)
    np.testing.assert_allclose(shifted["time"] - SHIFT, unshifted["time"], rtol=0, atol=1e-9)
    for name in shifted.dtype.names:
        if name != "time":
            np.testing.assert_allclose(shifted[name], unshifted[name], rtol=0, atol=1e-9, err_msg=name)
    rounds = np.flatnonzero(np.diff(unshifted["controller.train_loss"]))
    assert len(rounds) >= 3 and np.array_equal(
        np.flatnonzero(np.diff(shifted["controller.train_loss"])), rounds)


@pytest.mark.slow  # long co-simulations
@pytest.mark.parametrize("version,stop", [(2, 100.0), (3, 25.0)])
def test_the_paper_scenario_shifted_by_100_s_gives_the_same_run(fmus, fmus3, version, stop):
    """Start time and command moved by 100 s: the same outputs, training at the same times after
    the start, and the log says when on the host's clock (the whole paper run in FMI 2.0)."""
    from cosim.system import closed_loop
    from fmu_common.scenarios import get_scenario

    paper, b = get_scenario("paper"), built(fmus, fmus3, version)
    unshifted = closed_loop(b, paper, {"mode": "sdmrac"}, command_fmu=True).run(stop, H)
    shifted = closed_loop(b, paper, {"mode": "sdmrac"}, command_fmu=True,
                          scenario_start=SHIFT).run(SHIFT + stop, H, start_time=SHIFT)
    shifted_equals_unshifted(unshifted.data, shifted.data)
    if version == 2:
        assert shifted.data["command.r"].max() == 1.0 and shifted.data["command.r"].min() == -1.0
    events = [r.message for r in shifted.log if r.message.startswith("training round")]
    assert events[0].startswith("training round 1 at t = 105 s")


@pytest.mark.slow  # a native host
@pytest.mark.parametrize("version", [2, 3])
def test_the_shifted_paper_scenario_in_a_native_host(fmus, fmus3, version, tmp_path):
    from cosim.system import closed_loop
    from fmu_common.scenarios import get_scenario

    native_hosts.require()
    loop = native_hosts.compile_fmil_loop(tmp_path)
    paper, b, stop = get_scenario("paper"), built(fmus, fmus3, version), 25.0
    done = native_hosts.subprocess.run(
        [str(loop), str(tmp_path / "shifted.csv"), f"{SHIFT!r}:{SHIFT + stop!r}", repr(H),
         str(b["command"]), str(b["controller"]), str(b["plant"]), f"command.scenario={host_value('scenario', 'paper')}",
         f"command.scenario_start={SHIFT!r}", f"controller.mode={host_value('mode', 'sdmrac')}",
         f"plant.phi0={paper.x0[0]!r}", f"plant.p0={paper.x0[1]!r}"],
        env=native_hosts.clean_env(), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    unshifted = closed_loop(b, paper, {"mode": "sdmrac"}, command_fmu=True).run(stop, H).data
    shifted_equals_unshifted(unshifted, native_hosts.read_csv(tmp_path / "shifted.csv"))


# ---------------------------------------------------------------- Python warnings
def test_a_python_warning_during_a_step_goes_to_the_fmi_logger_not_to_stderr(monkeypatch):
    """numpy's RuntimeWarning (overflow ...) raised in a step reaches the host as a
    logStatusWarning message of the instance (the slave class is driven in this process)."""
    import warnings

    from fmu_common import host_protocol
    from fmu_plant import plant_behaviour
    from fmu_plant.plant_fmu import WingRockPlant

    integrate = plant_behaviour.wing_rock.integrate

    def overflowing(*args, **kwargs):
        np.float64(1e308) * np.float64(10.0)  # RuntimeWarning: overflow encountered
        return integrate(*args, **kwargs)

    monkeypatch.setattr(plant_behaviour.wing_rock, "integrate", overflowing)
    plant = WingRockPlant(instance_name="p", resources=".")
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = host_protocol._show_warning  # pytest records warnings itself
        plant.setup_experiment(0.0)
        plant.enter_initialization_mode()
        plant.exit_initialization_mode()
        assert plant.do_step(0.0, H)
        with pytest.warns(RuntimeWarning):  # outside an FMU's call: the host's, as before
            np.float64(1e308) * np.float64(10.0)
    warned = [m.msg for m in plant.log_queue if m.category == "logStatusWarning"]
    assert len(warned) == 1 and warned[0].startswith("RuntimeWarning: overflow encountered")
    assert "(test_fmi_semantics.py:" in warned[0]
