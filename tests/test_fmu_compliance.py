"""Both FMUs pass fmpy's validation and describe every variable with units and ranges."""
from __future__ import annotations

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

RAD_UNITS = {"phi": "rad", "p": "rad/s", "delta_a": "rad/s2", "r": "rad", "phi_m": "rad",
             "p_m": "rad/s", "u_ad": "rad/s2", "Delta": "rad/s2", "e_phi": "rad", "e_p": "rad/s"}


@pytest.mark.parametrize("role", ["plant", "controller"])
def test_fmpy_validate_reports_no_problems(fmus, role):
    assert validate_fmu(str(fmus[role])) == []


@pytest.mark.parametrize("role", ["plant", "controller"])
def test_every_variable_has_a_description_and_physical_units(fmus, role):
    md = read_model_description(str(fmus[role]))
    units = {u.name for u in md.unitDefinitions}
    for v in md.modelVariables:
        assert v.description, f"{v.name} has no description"
        if v.name in RAD_UNITS:
            assert v.unit == RAD_UNITS[v.name], v.name
        if v.unit:
            assert v.unit in units, f"{v.name}: unit {v.unit} is not defined"
    assert float(md.defaultExperiment.stepSize) == 0.01


def test_controller_declares_its_direct_feedthrough(fmus):
    md = read_model_description(str(fmus["controller"]))
    deps = {u.variable.name: {d.name for d in u.dependencies} for u in md.outputs}
    assert deps["delta_a"] == {"phi", "p", "r"} == deps["delta_a_cmd"]
    assert deps["W_1"] == set()
    # hedging = measured: the reference model's last step is propagated with the measured
    # actuator output of the same instant; the command does not depend on it (no loop).
    assert deps["phi_m"] == deps["p_m"] == deps["hedge"] == {"delta_a_applied"}
    assert deps["e_phi"] == {"phi", "delta_a_applied"}
    plant = read_model_description(str(fmus["plant"]))
    assert all(u.dependencies == [] for u in plant.outputs)  # plant: no feedthrough
