"""Pseudo-control hedging: the hedged reference model, the actuator paths, and the closed loop."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cosim.experiments.metrics import unhedged_reference
from cosim.inprocess import StepRefused, run_inprocess
from fmu_common.actuator import Actuator, ActuatorState, mean_output, path_between
from fmu_common.scenarios import get_scenario
from fmu_controller.config import ConfigError, ControllerConfig
from fmu_controller.controller import build_controller
from fmu_controller.hedging import hedge_pieces
from fmu_controller.modes import MODES, mode_info
from fmu_controller.reference_model import ReferenceModel
from fmu_plant import wing_rock

PAPER = get_scenario("paper")
H = 0.01
WN, ZETA = 2.0, 0.5


# ---------------------------------------------------------------- the hedged reference model
def _solve(x0, r, pieces, omega_n=WN, zeta=ZETA):
    """x_m after ``pieces`` by solve_ivp of x_m' = A_m x_m + B_m r - B nu_h(t), piece by piece."""
    a = np.array([[0.0, 1.0], [-omega_n ** 2, -2 * zeta * omega_n]])
    b = np.array([0.0, omega_n ** 2])
    x = np.array(x0, float)
    for d, n0, n1 in pieces:
        sol = solve_ivp(lambda s, y: a @ y + b * r - np.array([0.0, n0 + n1 * s]), (0.0, d), x,
                        method="DOP853", rtol=1e-12, atol=1e-14)
        x = sol.y[:, -1]
    return x


@pytest.mark.parametrize("pieces", [
    [(0.01, 1.5, 0.0)],                         # a held hedge (a position limit)
    [(0.01, 2.0, -150.0)],                      # a ramp over the whole step (a rate limit)
    [(0.004, 0.8, -200.0), (0.006, 0.0, 0.0)],  # a ramp that catches up, then nothing
    [(0.3, -1.0, 4.0), (0.7, 0.5, 0.0)],        # long pieces, both signs
])
def test_the_hedged_reference_model_is_integrated_exactly(pieces):
    ref = ReferenceModel(WN, ZETA)
    x0, r = np.array([0.3, -0.7]), 0.8
    assert np.allclose(ref.propagate_hedged(x0, r, pieces), _solve(x0, r, pieces), rtol=0, atol=1e-11)


def test_a_held_hedge_is_a_step_response_to_r_minus_nu_over_omega_squared():
    """By hand: with nu_h held, x_m'' = wn^2 (r - nu_h / wn^2 - phi_m) - 2 zeta wn p_m, so from rest
    phi_m(t) = r_eff (1 - e^{-zeta wn t} (cos wd t + zeta / sqrt(1 - zeta^2) sin wd t)),
    r_eff = r - nu_h / wn^2, and p_m(t) = r_eff wn / sqrt(1 - zeta^2) e^{-zeta wn t} sin wd t."""
    r, nu, t = 1.0, 2.0, 1.7
    r_eff = r - nu / WN ** 2  # 0.5 rad
    s = math.sqrt(1 - ZETA ** 2)
    wd = WN * s
    decay = math.exp(-ZETA * WN * t)
    phi = r_eff * (1 - decay * (math.cos(wd * t) + ZETA / s * math.sin(wd * t)))
    p = r_eff * WN / s * decay * math.sin(wd * t)
    ref = ReferenceModel(WN, ZETA)
    x = ref.propagate_hedged(np.zeros(2), r, [(t, nu, 0.0)])
    assert x == pytest.approx([phi, p], abs=1e-13)
    # ... and in steps of 0.01 s the same (the pieces compose exactly)
    y = np.zeros(2)
    for _ in range(170):
        y = ref.propagate_hedged(y, r, [(0.01, nu, 0.0)])
    assert y == pytest.approx([phi, p], abs=1e-12)


def test_a_zero_hedge_takes_the_unhedged_path_bit_for_bit():
    from fmu_controller.hedging import propagate
    ref = ReferenceModel(WN, ZETA)
    x0 = np.array([0.1, 0.2])
    assert np.array_equal(propagate(ref, x0, 1.0, H, [(H, 0.0, -0.0)]), ref.propagate(x0, 1.0, H))
    assert not np.array_equal(propagate(ref, x0, 1.0, H, [(H, 1e-9, 0.0)]), ref.propagate(x0, 1.0, H))


# ---------------------------------------------------------------- actuator paths
def test_mean_output_of_ramp_and_hold_by_hand():
    # 0.004 s from 1 rising at 100/s (mean 1.2), then 2 held 0.006 s: (0.0048 + 0.012) / 0.01
    assert mean_output([(0.004, 1.0, 100.0), (0.006, 1.4, 0.0)]) == pytest.approx(
        (0.004 * 1.2 + 0.006 * 1.4) / 0.01, rel=1e-14)


@pytest.mark.parametrize("start, end, rate, expected", [
    (0.0, 2.0, 0.0, [(H, 2.0, 0.0)]),                        # no rate limit: the end value held
    (0.0, 0.1, 20.0, [(0.005, 0.0, 20.0), (0.005, 0.1, 0.0)]),  # ramps at 20 and holds
    (1.0, 0.8, 20.0, [(H, 1.0, -20.0)]),                     # ramps over the whole step
    (0.0, 0.5, 20.0, [(H, 0.0, 50.0)]),                      # faster than the rate: a line
    (0.3, 0.3, 20.0, [(H, 0.3, 0.0)]),                       # nothing moves
])
def test_the_path_between_two_measurements(start, end, rate, expected):
    got = path_between(start, end, H, rate)
    assert len(got) == len(expected)
    for g, e in zip(got, expected):
        assert g == pytest.approx(e, rel=1e-12, abs=1e-15)
    d, a0, s = got[-1]
    assert a0 + s * d == pytest.approx(end, abs=1e-15)  # it ends at the measurement


def test_the_path_between_measurements_is_the_plant_actuators_path():
    """With the rate limit known and a target held over the step, the two-point path is exactly
    what the actuator did."""
    act = Actuator(3.0, 20.0)
    state = ActuatorState(0.2)
    for command in (5.0, 0.25, 0.21, -4.0):
        segments, after = act.step(state, 0.0, H, command)
        path = path_between(state.position, after.position, H, 20.0)
        assert np.allclose(path, segments, rtol=1e-12, atol=1e-15)
        state = after


# ---------------------------------------------------------------- configuration
@pytest.mark.parametrize("name", ["delta_a_limit", "delta_a_rate_limit", "delta_a_delay"])
def test_a_negative_actuator_parameter_is_refused_by_name(name):
    with pytest.raises(ConfigError, match=f"{name} = -1"):
        ControllerConfig(**{name: -1.0})
    with pytest.raises(ConfigError, match="hedging = 'sometimes'"):
        ControllerConfig(hedging="sometimes")


def test_the_command_respects_the_position_limit_and_the_hedge_is_what_it_cut():
    core = build_controller(ControllerConfig(mode="baseline", delta_a_limit=1.0))
    ev = core.evaluate(0.0, 0.0, 1.0)  # u_cmd = kr r = 4
    assert (ev.delta_a_cmd, ev.delta_a, ev.hedge) == (4.0, 1.0, 0.0)
    assert core.advance(0.0, 0.0, 1.0, H) is None
    assert core.evaluate(0.0, 0.0, 1.0).hedge == 3.0  # the mean over the step just taken
    free = ReferenceModel(WN, ZETA)
    assert np.allclose(core.ref.x_m, free.propagate_hedged(np.zeros(2), 1.0, [(H, 3.0, 0.0)]),
                       atol=1e-15)


def test_measured_hedging_needs_the_applied_input_once_it_has_stepped():
    core = build_controller(ControllerConfig(mode="mrac", hedging="measured"))
    assert core.advance(0.1, 0.0, 0.0, H, applied=0.0) is None
    with pytest.raises(ValueError, match="delta_a_applied"):
        core.evaluate(0.1, 0.0, 0.0)


# ---------------------------------------------------------------- closed loop (in-process)
def _run(controller, actuator, **kw):
    data, info = run_inprocess(PAPER, H, controller, actuator=actuator, **kw)
    e_ref = data["plant.phi"] - unhedged_reference(data, WN, ZETA, H)
    return data, float(np.sqrt(np.mean(e_ref ** 2))), info


def _told(actuator: Actuator) -> dict:
    return {"delta_a_limit": actuator.limit, "delta_a_rate_limit": actuator.rate,
            "delta_a_delay": actuator.delay}


@pytest.mark.parametrize("mode", MODES)
def test_defaults_and_hedging_off_are_bit_identical_without_an_actuator(mode):
    """Deep modes over 12 s: two training rounds swapped in (train_interval 5 s)."""
    stop = 12.0 if mode_info(mode).deep else 30.0
    default, _ = run_inprocess(PAPER, H, {"mode": mode}, stop_time=stop)
    for hedging in ("off", "measured", "model"):
        other, _ = run_inprocess(PAPER, H, {"mode": mode, "hedging": hedging}, stop_time=stop)
        assert np.array_equal(default, other), (mode, hedging)


def test_a_limit_that_is_never_reached_changes_nothing():
    """The command stays below 5.5 rad/s^2 on the paper run: a limit of 6 never acts, so hedging
    with it (model, or measured through the plant's actuator) is hedging = off, bit for bit."""
    wide = Actuator(6.0)
    off, _, _ = _run({"mode": "mrac", "hedging": "off", **_told(wide)}, wide, stop_time=40.0)
    assert 5.0 < np.abs(off["controller.delta_a"]).max() < 6.0
    for hedging in ("model", "measured"):
        other, _, _ = _run({"mode": "mrac", "hedging": hedging, **_told(wide)}, wide, stop_time=40.0)
        assert np.array_equal(off, other), hedging
        assert not other["controller.hedge"].any()


def _outcome(controller, actuator):
    """``(RMS phi - phi_ref [rad], max |W|)``, or ``None`` if the loop left |phi| <= 10 rad (the
    plant FMU's validity bound; in-process the controller refuses a non-finite step)."""
    try:
        data, rms, _ = _run(controller, actuator)
    except StepRefused:
        return None
    if not np.all(np.abs(data["plant.phi"]) <= 10.0):
        return None
    return rms, float(data["controller.W_norm"].max())


#: Oracle MRAC at Gamma = 100 (deterministic, so one run says it), with each actuator that makes
#: it fail unhedged (issue 18's table and its measurements): the hedged loop tracks the unhedged
#: reference model within the bound, and |W| stays near |W*| = 1.3.
CASES = {
    # (actuator, RMS bound with hedging [rad], what the unhedged loop does)
    "saturation 3 rad/s2, 20 rad/s3": (Actuator(3.0, 20.0), 0.035, "winds up"),       # 0.026 vs 0.060
    "saturation 2.75 rad/s2, 20 rad/s3": (Actuator(2.75, 20.0), 0.04, "diverges"),
    "rate limit 10 rad/s3": (Actuator(0.0, 10.0), 0.04, "diverges"),                 # 0.031
    "delay 0.1 s": (Actuator(0.0, 0.0, 0.1), 0.03, "diverges"),                      # 0.022
}


@pytest.mark.slow  # 100 s closed loops, three per actuator
@pytest.mark.parametrize("case", list(CASES))
def test_each_actuator_is_hedged_with_the_model_and_with_the_measurement(case):
    actuator, bound, unhedged = CASES[case]
    params = {"mode": "mrac", "Gamma": 100.0}
    model = _outcome({**params, "hedging": "model", **_told(actuator)}, actuator)
    measured = _outcome({**params, "hedging": "measured",
                         "delta_a_rate_limit": actuator.rate}, actuator)
    off = _outcome({**params, "hedging": "off", **_told(actuator)}, actuator)
    for hedged in (model, measured):
        assert hedged is not None and hedged[0] < bound and hedged[1] < 2.5, hedged
    if unhedged == "diverges":
        assert off is None
    else:
        assert off is not None and off[0] > 1.8 * model[0] and off[1] > 10.0


def test_measured_hedging_equals_the_model_when_the_model_is_the_actuator():
    """A position limit and a whole-step delay switch at communication points, so the measured
    path between two points is exact: both hedges, and so both runs, are the same bit for bit."""
    actuator = Actuator(3.0, 0.0, 0.05)
    params = {"mode": "mrac", "Gamma": 100.0, "delta_a_limit": 3.0}
    model, _, _ = _run({**params, "hedging": "model", "delta_a_delay": 0.05}, actuator)
    measured, _, _ = _run({**params, "hedging": "measured"}, actuator)
    assert np.array_equal(model, measured)
    assert np.abs(model["controller.hedge"]).max() > 1.0  # the hedge did act


def test_hedged_training_targets_are_the_true_uncertainty_under_saturation():
    """Measured targets take the input the actuator applied: under saturation they stay the true
    Delta at the buffer points (RMS and largest error), with the actuator's model and with its
    measured output (which revises the last step's input one step later); taking the command as
    applied (hedging off) biases them where the actuator saturated."""
    actuator = Actuator(3.0, 20.0)
    errors = {}
    for hedging in ("model", "measured", "off"):
        told = {"delta_a_rate_limit": actuator.rate} if hedging == "measured" else _told(actuator)
        params = {"mode": "dmrac", "Gamma": 10.0, "hidden_sizes": "16,16", "features": 6,
                  "hedging": hedging, **told}
        _, _, info = _run(params, actuator, stop_time=45.0,
                          probe=lambda core, data: (core.learner.buffer.data_x.copy(),
                                                    core.learner.buffer.y.copy()))
        x, y = info["probe"]
        truth = np.array([wing_rock.uncertainty(wing_rock.PAPER_WEIGHTS, *xi) for xi in x])
        errors[hedging] = (float(np.sqrt(np.mean((y - truth) ** 2))), float(np.abs(y - truth).max()))
    (rms_model, max_model), (rms_off, max_off) = errors["model"], errors["off"]
    assert max_model < 0.005 and rms_model < 0.002  # measured: 0.0024, 0.0013 rad/s^2
    assert max_off > 10 * max_model and rms_off > 10 * rms_model  # 0.084, 0.023
    rms_measured, max_measured = errors["measured"]
    assert max_measured < 0.005 and rms_measured < 0.002
