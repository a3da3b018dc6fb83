"""The built FMUs: no choice parameter is a String, bad codes are refused, names reach both
kinds of builds, and ModelStructure gives every output its exact dependencies."""
from __future__ import annotations

import pytest
from fmpy import read_model_description

from cosim.names import CHOICES, fmu_values
from fmu_common.variables import initial_dependencies
from fmu_controller.controller_behaviour import VARIABLES as CONTROLLER_VARIABLES
from fmu_plant.plant_behaviour import VARIABLES as PLANT_VARIABLES
from tests.fmi_driver import INIT_ERROR, Driven

ROLES = ("command", "controller", "plant")


@pytest.fixture(params=[2, 3], ids=["fmi2", "fmi3"])
def built(request, fmus, fmus3):
    return fmus if request.param == 2 else fmus3


def test_no_choice_parameter_of_the_three_fmus_is_a_string(built):
    strings, choices = [], {}
    for role in ROLES:
        for v in read_model_description(str(built[role])).modelVariables:
            if v.type == "String":
                strings.append(f"{role}.{v.name}")
            if v.name in CHOICES:
                choices[v.name] = (v.type, int(v.min), int(v.max), int(v.start))
    assert strings == ["controller.weights_file", "controller.save_weights_file"]
    assert set(choices) == set(CHOICES)
    for name, (type_, lo, hi, start) in choices.items():
        assert type_ in ("Integer", "Int32") and (lo, hi) == (0, len(CHOICES[name].choices) - 1)
        assert start == CHOICES[name].start, name


@pytest.mark.parametrize("code", [-1, 4])
def test_an_out_of_range_code_fails_initialization_with_the_codes(built, code):
    controller = Driven(built["controller"], "c", {"mode": code})
    try:
        assert controller.init_status == INIT_ERROR
        assert any(f"mode = {code} is out of range; valid range one of the codes 0 = baseline, "
                   f"1 = mrac, 2 = dmrac, 3 = sdmrac" in text for _, _, text in controller.messages)
    finally:
        controller.close()


def test_a_name_reaches_a_build_as_the_type_it_declares():
    """This build: codes and hidden_1..4; an older build with String choices: names and text."""
    settings = {"mode": "mrac", "hedging": "off", "hidden_sizes": "16,8", "Gamma": 5.0}
    new = {v.name: v.type for v in CONTROLLER_VARIABLES}
    assert fmu_values(settings, new) == {"mode": 1, "hedging": 2, "hidden_1": 16, "hidden_2": 8,
                                         "hidden_3": 0, "hidden_4": 0, "Gamma": 5.0}
    old = {"mode": "String", "hedging": "String", "hidden_sizes": "String", "Gamma": "Real"}
    assert fmu_values(settings, old) == settings
    with pytest.raises(ValueError, match="mode = 'MRAC' is not valid; expected one of baseline, "
                                         "mrac, dmrac, sdmrac"):
        fmu_values({"mode": "MRAC"}, new)


def _structure(path):
    """``{output: (dependencies, initial dependencies)}`` by variable name, from the XML."""
    md = read_model_description(str(path))
    return {u.variable.name: ({d.name for d in u.dependencies}, None) for u in md.outputs}, \
        {u.variable.name: {d.name for d in u.dependencies} for u in md.initialUnknowns}


def test_every_output_has_its_exact_dependencies(built):
    for role in ROLES:
        outputs, initial = _structure(built[role])
        assert set(initial) == set(outputs), role
    _, plant = _structure(built["plant"])
    assert plant["phi"] == {"phi0", "sensor_noise_phi", "seed"}  # not delta_a: no algebraic loop
    assert plant["p"] == {"p0", "sensor_noise_p", "seed"}
    assert plant["delta_a_applied"] == set()
    outputs, controller = _structure(built["controller"])
    parameters = {v.name for v in CONTROLLER_VARIABLES if v.causality == "parameter"}
    assert outputs["delta_a"][0] == {"phi", "p", "r"}
    assert controller["delta_a"] == {"phi", "p", "r"} | parameters
    assert controller["W_norm"] == parameters


def test_initial_dependencies_name_only_inputs_and_parameters():
    phi = next(v for v in PLANT_VARIABLES if v.name == "phi")
    assert initial_dependencies(phi, PLANT_VARIABLES) == ("phi0", "sensor_noise_phi", "seed")
    with pytest.raises(ValueError, match=r"initial dependencies \['Delta'\] are not inputs or parameters"):
        initial_dependencies(phi.__class__(**{**phi.__dict__, "initial_depends_on": ("Delta",)}),
                             PLANT_VARIABLES)
