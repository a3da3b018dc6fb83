"""Property-based robustness: random parameters and input sequences, through fmpy.

Whatever the values (non-finite, extreme, out of range), every FMI call either
succeeds with finite outputs or returns a clean non-fatal status
(fmi2Discard); the process never crashes and no call is fatal.
"""
from __future__ import annotations

import math

from fmpy.fmi1 import FMICallException
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.fmi_driver import Driven

nasty = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.sampled_from([0.0, -0.0, 1e-300, 1e300, -1e300, 1e6, -1e6, math.nan, math.inf, -math.inf]),
    st.floats(-10, 10),
)
steps = st.one_of(st.sampled_from([0.01, 0.05, 0.0, -0.01, 1e9, math.nan]),
                  st.floats(1e-5, 0.2))

PLANT_PARAMS = ["W0", "W1", "W2", "W3", "W4", "W5", "phi0", "p0", "max_step"]
CONTROLLER_REALS = ["Gamma", "W_max", "proj_eps", "omega_n", "zeta", "Kx_phi", "Kx_p", "kr",
                    "rbf_phi_max", "rbf_p_max"]


def _outputs(f: Driven) -> list[float]:
    names = [v.name for v in f.md.modelVariables if v.causality == "output"]
    return f.get(*names)


def _exercise(f: Driven, inputs: list[dict[str, float]], step_sizes: list[float]) -> None:
    t = 0.0
    assert all(math.isfinite(x) for x in _outputs(f))
    for values, h in zip(inputs, step_sizes):
        f.set(**values)
        assert all(math.isfinite(x) for x in _outputs(f))
        try:
            f.step(t, h)
            t += h
        except FMICallException as exc:
            assert exc.status == 2, f"doStep returned status {exc.status}, messages {f.messages[-3:]}"
        assert all(math.isfinite(x) for x in _outputs(f))
    assert not any(m[0] == "fatal" for m in f.messages)


SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                          HealthCheck.function_scoped_fixture])


@SETTINGS
@given(params=st.dictionaries(st.sampled_from(PLANT_PARAMS), nasty, max_size=4),
       inputs=st.lists(nasty, min_size=1, max_size=25), step_sizes=st.lists(steps, min_size=25, max_size=25))
def test_plant_survives_random_parameters_and_inputs(fmus, params, inputs, step_sizes):
    f = Driven(fmus["plant"], "plant", params)
    _exercise(f, [{"delta_a": u} for u in inputs], step_sizes)
    f.close()


@SETTINGS
@given(mode=st.sampled_from([0, 1, -1, 9]), basis=st.sampled_from([0, 1, 2]),  # codes, some out of range
       params=st.dictionaries(st.sampled_from(CONTROLLER_REALS), nasty, max_size=4),
       inputs=st.lists(st.tuples(nasty, nasty, nasty), min_size=1, max_size=25),
       step_sizes=st.lists(steps, min_size=25, max_size=25))
def test_controller_survives_random_parameters_and_inputs(fmus, mode, basis, params, inputs, step_sizes):
    f = Driven(fmus["controller"], "controller", {"mode": mode, "basis": basis, **params})
    _exercise(f, [{"phi": a, "p": b, "r": c} for a, b, c in inputs], step_sizes)
    f.close()
