"""The controller's parameters are declared once, on ControllerConfig; the FMU variables follow."""
from __future__ import annotations

from dataclasses import fields

import pytest

from fmu_controller.config import (HIDDEN_NAMES, PARAMETERS, SETTINGS, ConfigError, ControllerConfig,
                                   hidden_parameters)
from fmu_controller.controller_behaviour import VARIABLES
from fmu_command.command_behaviour import VARIABLES as COMMAND_VARIABLES
from fmu_plant.plant_behaviour import VARIABLES as PLANT_VARIABLES

PYTHON_TYPE = {"Real": float, "Integer": int, "String": str}
FMU_PARAMETERS = {v.name: v for v in PARAMETERS}


def test_every_config_field_is_one_setting_with_its_default_and_type():
    defaults = ControllerConfig()
    assert [v.name for v in SETTINGS] == [f.name for f in fields(ControllerConfig)]
    for var in SETTINGS:
        assert var.causality == "parameter"
        assert type(var.start) is PYTHON_TYPE[var.type], var.name  # e.g. 10.0, not 10, for a Real
        assert var.start == getattr(defaults, var.name)
        assert var.check(var.start) is None, var.name  # the default lies in its own range
    assert [v for v in VARIABLES if v.causality == "parameter"] == list(PARAMETERS)


def test_the_fmu_parameters_are_the_settings_with_choices_as_integer_codes():
    """Only file paths are Strings; a choice's code is its position, its default the default's."""
    settings = {v.name: v for v in SETTINGS}
    assert [v.name for v in PARAMETERS] == [
        "hidden_1" if v.name == "hidden_sizes" else v.name for v in SETTINGS] + list(HIDDEN_NAMES[1:])
    strings = [v.name for v in (*PARAMETERS, *COMMAND_VARIABLES, *PLANT_VARIABLES) if v.type == "String"]
    assert strings == ["weights_file", "save_weights_file"]
    for name, setting in settings.items():
        if setting.choices:
            code = FMU_PARAMETERS[name]
            assert (code.type, code.min, code.max) == ("Integer", 0, len(setting.choices) - 1)
            assert setting.choices[code.start] == setting.start
            assert all(f"{i} = {c}" in code.description for i, c in enumerate(setting.choices))
    widths = [FMU_PARAMETERS[n].start for n in HIDDEN_NAMES]
    assert ",".join(str(w) for w in widths if w) == ControllerConfig().hidden_sizes


def test_from_values_takes_the_fmu_codes_and_refuses_out_of_range_ones():
    mode = FMU_PARAMETERS["mode"]
    for code, name in enumerate(mode.choices):
        assert ControllerConfig.from_values({"mode": code}).mode == name
        assert mode.code_of(name) == code and mode.name_of(code) == name
    with pytest.raises(ConfigError, match=r"mode = 4 is out of range; valid range one of the codes "
                                          r"0 = baseline, 1 = mrac, 2 = dmrac, 3 = sdmrac"):
        ControllerConfig.from_values({"mode": 4})
    with pytest.raises(ValueError, match="mode = 'pid' is not valid; expected one of baseline, mrac"):
        mode.code_of("pid")


def test_hidden_layers_round_trip_through_the_fmu_integers():
    assert hidden_parameters("16,32,8") == {"hidden_1": 16, "hidden_2": 32, "hidden_3": 8, "hidden_4": 0}
    config = ControllerConfig.from_values({**hidden_parameters("16,32,8"), "mode": "dmrac"})
    assert config.hidden_layers() == (16, 32, 8)
    assert ControllerConfig.from_values(hidden_parameters("")).hidden_layers() == ()
    with pytest.raises(ConfigError, match="a hidden layer follows an absent one"):
        ControllerConfig.from_values({"hidden_1": 0, "hidden_2": 5})
    with pytest.raises(ConfigError, match=r"hidden_3 = 5000 is out of range; valid range \[0, 4096\]"):
        ControllerConfig.from_values({"hidden_3": 5000})
    with pytest.raises(ConfigError, match="at most 4 hidden layers"):
        ControllerConfig(hidden_sizes="1,2,3,4,5")


def test_the_declared_ranges_are_what_the_configuration_enforces():
    gamma = FMU_PARAMETERS["Gamma"]
    assert gamma.variability == "tunable" and gamma.min == 1e-9
    with pytest.raises(ConfigError, match=r"Gamma = 0.0 is out of range; valid range \[1e-09, 1e\+06\]"):
        ControllerConfig(Gamma=0.0)
    with pytest.raises(ConfigError, match="mode = 'pid' is not valid"):
        ControllerConfig(mode="pid")


@pytest.mark.parametrize("name,value,kind", [("train_steps", "abc", "an integer"),
                                             ("Gamma", "fast", "a number"),
                                             ("Gamma", True, "a number")])
def test_a_value_of_the_wrong_kind_is_a_config_error_naming_it(name, value, kind):
    with pytest.raises(ConfigError, match=f"{name} = {value!r} is not {kind}"):
        ControllerConfig.from_values({name: value})
