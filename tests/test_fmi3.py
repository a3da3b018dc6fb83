"""The FMI 3.0 variants of the three FMUs (pythonfmu3): one behaviour, the same numbers as FMI 2.0.

Each FMU's behaviour class is shared by its FMI 2.0 and FMI 3.0 scripts
(``fmu_common/slave_core.py``), so the FMI 3.0 loop must reproduce the FMI
2.0 loop and the in-process core bit for bit, through this project's master
(fmpy's FMI 3.0 API) and through ecos (Jacobi).
"""
from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pytest
from attrs import astuple  # fmpy's records are attrs classes that compare by identity
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from cosim.build import RECIPES, RECIPES_FMI3, build_fmu
from cosim.inprocess import run_inprocess
from cosim.master import SimulationError
from cosim.names import CHOICES as SETTING
from cosim.system import closed_loop
from fmu_common.scenarios import SCENARIOS
from tests.fmi_driver import Driven
from tests.interop import (CONTROLLER, H, LINKS, N_STEPS, SCENARIO, START_VALUES, STOP, TOLERANCE,
                           ecos_run, jacobi_reference, master_trajectory, max_differences, record,
                           require_ecospy)

ROOT = Path(__file__).resolve().parent.parent
ROLES = ("plant", "controller", "command")
FMI3_TYPE = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
PLANT_START = {"phi0": SCENARIO.x0[0], "p0": SCENARIO.x0[1]}


@pytest.fixture(scope="module")
def loop3(fmus3) -> dict:
    """The interoperability loop of FMI 3.0 FMUs in this project's master: ``{algorithm: Result}``."""
    return {alg: closed_loop(fmus3, SCENARIO, CONTROLLER, algorithm=alg, command_fmu=True).run(STOP, H)
            for alg in ("jacobi", "gauss-seidel")}


def assert_same_columns(got, want) -> None:
    assert got.data.dtype.names == want.data.dtype.names
    for column in want.data.dtype.names:
        assert np.array_equal(got[column], want[column]), column


# ---------------------------------------------------------------------- build and modelDescription
def test_fmi3_fmus_sit_next_to_the_fmi2_ones_and_are_reused(fmus, fmus3):
    for role in ROLES:
        name = RECIPES[role].name
        assert fmus3[role] == fmus[role].with_name(f"{name}-fmi3.fmu")
        assert build_fmu(RECIPES_FMI3[role], fmus3[role].parent) == (fmus3[role], False)
        assert build_fmu(RECIPES[role], fmus[role].parent) == (fmus[role], False)
        with zipfile.ZipFile(fmus3[role]) as fmu:
            files = fmu.namelist()
        assert f"binaries/x86_64-linux/{name}.so" in files
        assert any(f.endswith(f"/{RECIPES_FMI3[role].script.name}") for f in files)
        assert not any(f.startswith("resources/") and "/pythonfmu/" in f for f in files)  # pythonfmu3 only


@pytest.mark.parametrize("role", ROLES)
def test_fmpy_validate_reports_no_problems(fmus3, role):
    assert validate_fmu(str(fmus3[role])) == []


@pytest.mark.parametrize("role", ROLES)
def test_variables_are_those_of_fmi2_in_fmi3_types_plus_time(fmus, fmus3, role):
    md2, md3 = read_model_description(str(fmus[role])), read_model_description(str(fmus3[role]))
    assert (md3.fmiVersion, md3.modelName, md3.description) == ("3.0", md2.modelName, md2.description)
    assert astuple(md3.defaultExperiment) == astuple(md2.defaultExperiment)
    v2 = {v.name: v for v in md2.modelVariables}
    v3 = {v.name: v for v in md3.modelVariables}
    time = v3.pop("time")
    assert (time.causality, time.variability, time.unit, time.valueReference) == (
        "independent", "continuous", "s", len(v2))
    assert list(v3) == list(v2)
    for name, a in v2.items():
        b = v3[name]
        assert b.type == FMI3_TYPE[a.type], name
        assert b.description and b.description == a.description, name
        for attr in ("valueReference", "causality", "variability", "initial", "unit", "min", "max",
                     "start"):
            assert getattr(b, attr) == getattr(a, attr), (name, attr)
    units2 = {u.name: astuple(u.baseUnit) for u in md2.unitDefinitions}
    units3 = {u.name: astuple(u.baseUnit) for u in md3.unitDefinitions}
    assert {n: units3[n] for n in units2} == units2 and set(units3) - set(units2) <= {"s"}
    assert all(v.unit in units3 for v in md3.modelVariables if v.unit)

    def structure(md) -> tuple:
        return ({u.variable.name: sorted(d.name for d in u.dependencies) for u in md.outputs},
                sorted(u.variable.name for u in md.initialUnknowns))

    assert structure(md3) == structure(md2)
    with zipfile.ZipFile(fmus3[role]) as fmu:
        cosim = ElementTree.fromstring(fmu.read("modelDescription.xml")).find("CoSimulation").attrib
    for option in ("canGetAndSetFMUState", "canSerializeFMUState",
                   "canHandleVariableCommunicationStepSize"):
        assert cosim[option] == "true", option


def test_fmi3_scripts_import_no_pythonfmu_and_behaviours_no_pythonfmu_at_all():
    code = """
import sys
sys.modules["pythonfmu"] = sys.modules["pythonfmu3"] = None  # importing either now fails
import fmu_plant.plant_behaviour, fmu_controller.controller_behaviour, fmu_command.command_behaviour
del sys.modules["pythonfmu3"]
from fmu_plant.plant_fmu3 import WingRockPlant
from fmu_controller.controller_fmu3 import SDMRACController
from fmu_command.command_fmu3 import ScenarioCommand
for cls in (WingRockPlant, SDMRACController, ScenarioCommand):
    cls(instance_name="x", resources=".").to_xml()
print(sorted(m for m, mod in sys.modules.items() if m.split(".")[0] == "pythonfmu" and mod))
"""
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == "[]"


# ---------------------------------------------------------------------- closed loops in fmpy
@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_closed_loop_equals_the_fmi2_loop_bit_for_bit(loop3, interop_master, algorithm):
    assert_same_columns(loop3[algorithm], interop_master[algorithm])
    assert len(loop3[algorithm].data) == N_STEPS + 1
    assert np.ptp(loop3[algorithm]["plant.phi"]) > 1.5  # the +-1 rad commands are followed


def test_closed_loop_equals_the_inprocess_core(loop3):
    data, _ = run_inprocess(SCENARIO, H, CONTROLLER)
    for column in data.dtype.names:
        assert np.array_equal(loop3["gauss-seidel"][column], data[column]), column
    diff = max_differences(master_trajectory(loop3["jacobi"]), jacobi_reference())
    record("fmpy (this project's master, FMI 3.0 FMUs, Jacobi)", **diff,
           vs_fmi2="bit for bit, Jacobi and Gauss-Seidel")
    assert max(diff.values()) < TOLERANCE


def test_fmi2_and_fmi3_fmus_mix_in_one_system(fmus, fmus3, interop_master):
    mixed = {"command": fmus["command"], "controller": fmus3["controller"], "plant": fmus["plant"]}
    run = closed_loop(mixed, SCENARIO, CONTROLLER, command_fmu=True).run(STOP, H)
    assert_same_columns(run, interop_master["gauss-seidel"])


def test_a_20_s_sdmrac_run_through_fmi3_equals_the_fmi2_run(fmus, fmus3):
    runs = [closed_loop(f, SCENARIO, {"mode": "sdmrac"}, command_fmu=True).run(20.0, H)
            for f in (fmus, fmus3)]
    assert runs[1]["controller.train_count"][-1] >= 1 and runs[1]["controller.u_ad_std"].max() > 0
    assert_same_columns(runs[1], runs[0])


def test_problems_reach_the_master_through_the_fmi3_logger(fmus3):
    with pytest.raises(SimulationError, match="controller failed at t = 0 s during initialize: "
                                              "initialization failed: Gamma = -3") as bad:
        closed_loop(fmus3, SCENARIO, {"mode": "mrac", "Gamma": -3.0}, command_fmu=True).run(1.0, H)
    assert any(r.instance == "controller" and r.status == "error" for r in bad.value.result.log)
    with pytest.raises(SimulationError, match=r"plant failed at t = 20(\.\d+)? s during step: .*"
                                              r"validity bound.*\(fmi3DoStep failed") as refused:
        closed_loop(fmus3, SCENARIO, {"mode": "baseline", "kr": 400000.0},
                    command_fmu=True).run(30.0, H)
    assert 20.0 <= refused.value.result["time"][-1] < 21.0


def test_bad_input_and_step_size_are_discarded_and_leave_the_fmi3_plant_untouched(fmus3):
    plant = Driven(fmus3["plant"], "p", PLANT_START)
    before = plant.get("phi", "p", "time")
    plant.set(delta_a=float("nan"))
    assert plant.try_step(0.0, H) == "discard"
    plant.set(delta_a=0.0)
    assert plant.try_step(0.0, -1.0) == "discard"
    assert plant.get("phi", "p", "time") == before == [*SCENARIO.x0, 0.0]
    discarded = " | ".join(m for status, _, m in plant.messages if status == "discard")
    assert "input delta_a = nan is not finite" in discarded
    assert "communication step size -1.0 s is not valid" in discarded
    assert plant.try_step(0.0, H) == "ok" and plant.get("time") == [H]
    plant.close()


# ---------------------------------------------------------------------- FMU state, strings, time
def _gauss_seidel(controller: Driven, plant: Driven, k0: int, k1: int) -> np.ndarray:
    """Steps ``k0..k1-1`` by hand: ``(phi, p, delta_a, W_norm)`` at each ``t_k = k h``."""
    rows = []
    for k in range(k0, k1):
        t = k * H
        phi, p = plant.get("phi", "p")
        controller.set(phi=phi, p=p, r=SCENARIO.command(t))
        u, w = controller.get("delta_a", "W_norm")
        plant.set(delta_a=u)
        rows.append((phi, p, u, w))
        controller.step(t, H)
        plant.step(t, H)
    return np.array(rows)


def test_state_get_set_and_serialize_give_identical_continuation(fmus3):
    pair = [Driven(fmus3["controller"], "c", {"mode": "mrac"}), Driven(fmus3["plant"], "p", PLANT_START)]
    half, end = N_STEPS // 2, N_STEPS
    _gauss_seidel(*pair, 0, half)
    states = [d.get_state() for d in pair]
    blobs = [d.serialize(s) for d, s in zip(pair, states)]
    first = _gauss_seidel(*pair, half, end)
    assert [d.get("time")[0] for d in pair] == [(end - 1) * H + H] * 2
    for d, s in zip(pair, states):
        d.set_state(s)
    assert [d.get("time")[0] for d in pair] == [(half - 1) * H + H] * 2
    again = _gauss_seidel(*pair, half, end)
    fresh = [Driven(fmus3["controller"], "c2", {"mode": "mrac"}), Driven(fmus3["plant"], "p2", PLANT_START)]
    for d, blob in zip(fresh, blobs):
        d.set_state(d.deserialize(blob))
    resumed = _gauss_seidel(*fresh, half, end)
    for d in (*pair, *fresh):
        d.close()
    assert np.array_equal(first, again) and np.array_equal(first, resumed)
    assert np.ptp(first[:, 2]) > 0.5  # the second half has real activity (the -1 rad step at 60 s)


def test_an_fmi2_state_is_refused_by_the_fmi3_fmu_which_stays_usable(fmus, fmus3):
    plant2 = Driven(fmus["plant"], "p2", PLANT_START)
    blob = plant2.serialize(plant2.get_state())
    plant2.close()
    plant3 = Driven(fmus3["plant"], "p3", PLANT_START)
    assert plant3.status_of(plant3.deserialize, blob) == "error"
    assert plant3.messages[-1] == (
        "error", "logStatusError", f"fmi3DeserializeFMUState: {len(blob)} bytes refused: it is a "
        "state of WingRockPlant (fmi2), not of WingRockPlant (fmi3)")
    assert plant3.try_step(0.0, H) == "ok" and plant3.get("time") == [H]
    plant3.close()


def test_fmpy_reads_the_fmi3_choices_back_as_their_codes(fmus3):
    controller = Driven(fmus3["controller"], "c", {"mode": "mrac", "basis": "rbf"})
    mode, basis = (SETTING[n] for n in ("mode", "basis"))
    assert controller.get("mode", "basis", "n_weights") == [mode.code_of("mrac"), basis.code_of("rbf"), 26]
    controller.close()


def test_fmi3_command_takes_its_clock_from_the_master_after_a_step(fmus3):
    command = Driven(fmus3["command"], "cmd", {"scenario": "paper"}, start_time=19.95)
    command.step(19.95, 0.05)
    assert command.get("r", "time") == [1.0, 19.95 + 0.05]
    command.close()


def test_fmi3_command_starts_at_the_start_time(fmus3):
    """pythonfmu3 0.3.4 drops the start time of fmi3EnterInitializationMode; the native loader
    passes it on, so r(t_0) and ``time`` are right before the first step."""
    command = Driven(fmus3["command"], "cmd", {"scenario": "paper"}, start_time=20.0)
    values = command.get("r", "time")
    command.close()
    assert values == [1.0, 20.0]


# ---------------------------------------------------------------------- ecos
@pytest.fixture(scope="module")
def ecospy():
    """ecospy, or a skip that says what to install."""
    return require_ecospy()


def _ecos_structure(ecospy, fmus3):
    structure = ecospy.EcosSimulationStructure()
    for role in ROLES:
        structure.add_model(role, str(fmus3[role]))
    for src, out, dst, inp in LINKS:
        structure.make_real_connection(f"{src}::{out}", f"{dst}::{inp}")
    structure.add_parameter_set("start", {f"{role}::{var}": value for role, values in START_VALUES.items()
                                          for var, value in values.items()})
    return structure


def test_ecos_runs_the_fmi3_loop_like_the_inprocess_jacobi_reference(ecospy, fmus3, tmp_path,
                                                                   monkeypatch):
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    with ecospy.EcosSimulation(structure=_ecos_structure(ecospy, fmus3), step_size=H) as sim:
        got = ecos_run(sim, "start")  # the choices mode and scenario are applied (their codes)
        sim.terminate()
    diff = max_differences(got, jacobi_reference())
    record("ecos (ecospy API, FMI 3.0 FMUs)", **diff)
    assert max(diff.values()) < TOLERANCE


def test_ecos_reads_back_the_fmi3_choice_parameters(ecospy, fmus3, tmp_path, monkeypatch):
    """The choices are Integers: ecos 0.7.2 reads FMI 3.0 Strings back as '' (they were Strings)."""
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    with ecospy.EcosSimulation(structure=_ecos_structure(ecospy, fmus3), step_size=H) as sim:
        assert sim.init(parameter_set="start"), ecospy.EcosLib.get_last_error()
        mode = sim.get_integer("controller::mode")
        scenario = sim.get_integer("command::scenario")
        sim.terminate()
    assert SETTING["mode"].name_of(mode) == CONTROLLER["mode"]
    assert list(SCENARIOS)[scenario] == SCENARIO.name
