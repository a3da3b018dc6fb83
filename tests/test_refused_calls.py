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
