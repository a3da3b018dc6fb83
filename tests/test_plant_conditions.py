"""Realistic conditions in the plant FMU: sensor noise, actuator limits and a transport delay.

Each is checked through the FMU (fmpy) against an independent computation:
numpy's generator for the noise sequence, closed-form integrals of the
actuator's piecewise-linear output for the limits and the delay (with
``W = 0`` the plant is a double integrator, ``p_dot = a(t)``, which RK4
integrates exactly for an input linear in time).
"""
from __future__ import annotations

import numpy as np
import pytest

from fmu_plant import wing_rock
from fmu_common.actuator import Actuator, ActuatorState
from tests.fmi_driver import Driven

H = 0.01
ZERO_W = {f"W{i}": 0.0 for i in range(6)}
START = {"phi0": 0.1, "p0": -0.2}
#: Every condition on at once, with a delay that is not a whole number of steps.
ALL_ON = {"sensor_noise_phi": 0.01, "sensor_noise_p": 0.05, "seed": 7, "delta_a_limit": 3.0,
          "delta_a_rate_limit": 40.0, "delta_a_delay": 0.025}


def commands(n: int, seed: int = 3) -> np.ndarray:
    """Random commands large enough to hit a limit of 3 rad/s^2 and a rate of 40 rad/s^3 at h = 0.01 s."""
    return 4.0 * np.random.default_rng(seed).standard_normal(n)


def run_open(plant: Driven, us, t0: float = 0.0, k0: int = 0) -> np.ndarray:
    """Step ``plant`` with the given commands; rows ``[phi, p, phi_true, p_true, delta_a_applied]`` after each step."""
    rows = []
    for k, u in enumerate(us, start=k0):
        plant.set(delta_a=float(u))
        plant.step(t0 + k * H, H)
        rows.append(plant.get("phi", "p", "phi_true", "p_true", "delta_a_applied"))
    return np.array(rows)


def run_closed(plant: Driven, k0: int, k1: int, excitation: np.ndarray) -> np.ndarray:
    """Closed with ``u = -4 phi - 2 p + excitation_k`` on the measured outputs (noise enters the loop)."""
    rows = []
    for k in range(k0, k1):
        phi, p = plant.get("phi", "p")
        plant.set(delta_a=-4.0 * phi - 2.0 * p + float(excitation[k]))
        plant.step(k * H, H)
        rows.append(plant.get("phi", "p", "phi_true", "p_true", "delta_a_applied", "Delta"))
    return np.array(rows)


def double_integrator(x0, pieces) -> tuple[float, float]:
    """Exact ``(phi, p)`` of ``phi_dot = p``, ``p_dot = a0 + m tau`` over ``(duration, a0, m)`` pieces."""
    phi, p = x0
    for T, a0, m in pieces:
        phi, p = phi + p * T + a0 * T ** 2 / 2 + m * T ** 3 / 6, p + a0 * T + m * T ** 2 / 2
    return phi, p


# ---------------------------------------------------------------------- sensor noise
def test_noise_has_the_stated_mean_and_deviation_and_is_white(fmus):
    n = 20_000
    plant = Driven(fmus["plant"], parameters={**ZERO_W, "phi0": 0.0, "p0": 0.0, "sensor_noise_phi": 0.01,
                                              "sensor_noise_p": 0.05, "seed": 11})
    rows = run_open(plant, np.zeros(n))
    plant.close()
    assert np.all(rows[:, 2:4] == 0.0)  # the true state stays at rest
    noise = rows[:, :2]
    for column, std in ((0, 0.01), (1, 0.05)):
        z = noise[:, column] / std
        assert abs(z.mean()) < 4.0 / np.sqrt(n)
        assert abs(z.std() - 1.0) < 0.03
        assert abs(np.corrcoef(z[:-1], z[1:])[0, 1]) < 4.0 / np.sqrt(n)  # one draw per point
    assert abs(np.corrcoef(noise[:, 0], noise[:, 1])[0, 1]) < 4.0 / np.sqrt(n)


def test_noise_is_numpys_pcg64_sequence_one_pair_per_communication_point(fmus):
    plant = Driven(fmus["plant"], parameters={**START, "sensor_noise_phi": 0.02, "sensor_noise_p": 0.3,
                                              "seed": 5})
    first = plant.get("phi", "p", "phi_true", "p_true")
    rows = run_open(plant, commands(50))
    plant.close()
    z = np.random.default_rng(5).standard_normal((51, 2))
    assert first[2:] == [START["phi0"], START["p0"]]
    assert first[:2] == [START["phi0"] + 0.02 * z[0, 0], START["p0"] + 0.3 * z[0, 1]]
    assert np.array_equal(rows[:, 0], rows[:, 2] + 0.02 * z[1:, 0])
    assert np.array_equal(rows[:, 1], rows[:, 3] + 0.3 * z[1:, 1])


def test_same_seed_gives_the_same_run_and_another_seed_another(fmus):
    def run(seed: int) -> np.ndarray:
        plant = Driven(fmus["plant"], parameters={**START, **ALL_ON, "seed": seed})
        rows = run_closed(plant, 0, 300, commands(300))
        plant.close()
        return rows

    a, b, c = run(7), run(7), run(8)
    assert np.array_equal(a, b)
    assert not np.array_equal(a[:, :2], c[:, :2]) and np.abs(a - c).max() > 1e-3


def test_a_refused_step_draws_no_noise(fmus):
    params = {**START, "sensor_noise_phi": 0.01, "sensor_noise_p": 0.05}
    plain = Driven(fmus["plant"], "plain", params)
    want = run_open(plain, commands(20))
    plain.close()
    plant = Driven(fmus["plant"], "retried", params)
    plant.set(delta_a=float("nan"))
    before = plant.get("phi", "p")
    assert plant.try_step(0.0, H) == "discard"
    assert plant.get("phi", "p") == before
    assert np.array_equal(run_open(plant, commands(20)), want)
    plant.close()


def test_without_noise_the_measurement_is_the_true_state(fmus):
    plant = Driven(fmus["plant"], parameters={**START, "seed": 99})
    rows = run_open(plant, commands(100))
    plant.close()
    assert np.array_equal(rows[:, :2], rows[:, 2:4])


# ---------------------------------------------------------------------- actuator
def ramp(a: float, target: float, rate: float, h: float) -> tuple[list, float]:
    """An ideal rate limiter over one step of constant target: pieces and end value, in closed form."""
    reach = abs(target - a) / rate
    slope = rate if target > a else -rate
    if reach >= h:
        return [(h, a, slope)], a + slope * h
    return [(reach, a, slope), (h - reach, target, 0.0)], target


def test_saturation_clips_the_applied_input(fmus):
    us = commands(200)
    plant = Driven(fmus["plant"], parameters={**ZERO_W, **START, "delta_a_limit": 3.0})
    rows = run_open(plant, us)
    plant.close()
    applied = np.clip(us, -3.0, 3.0)
    assert np.count_nonzero(applied != us) > 50  # the limit acts often
    assert np.array_equal(rows[:, 4], applied)
    x = START["phi0"], START["p0"]
    for k, u in enumerate(applied):
        x = double_integrator(x, [(H, u, 0.0)])
        assert rows[k, 2:4] == pytest.approx(x, abs=1e-12)


def test_rate_limit_ramps_inside_the_step_as_in_closed_form(fmus):
    us = commands(300)
    plant = Driven(fmus["plant"], parameters={**ZERO_W, **START, "delta_a_limit": 3.0,
                                              "delta_a_rate_limit": 40.0})
    rows = run_open(plant, us)
    plant.close()
    a, x = 0.0, (START["phi0"], START["p0"])
    ramps = reached = 0
    for k, u in enumerate(us):
        target = min(max(u, -3.0), 3.0)
        pieces, a_next = ramp(a, target, 40.0, H)
        assert a_next == pytest.approx(a + np.clip(target - a, -40.0 * H, 40.0 * H), abs=1e-15)  # discrete view
        x = double_integrator(x, pieces)
        ramps += len(pieces) == 1
        reached += len(pieces) == 2
        assert rows[k, 4] == a_next
        assert rows[k, 2:4] == pytest.approx(x, abs=1e-12)
        a = a_next
    assert ramps > 100 and reached > 20  # both cases are exercised
    assert np.abs(np.diff(np.r_[0.0, rows[:, 4]])).max() <= 40.0 * H * (1 + 1e-12)
    assert np.abs(rows[:, 4]).max() <= 3.0


def test_a_delay_of_k_steps_shifts_the_input_by_exactly_k_steps(fmus):
    us = commands(150)  # open-loop wing rock diverges: 1.5 s of it
    delayed = Driven(fmus["plant"], "delayed", {**START, "delta_a_delay": 0.03})
    shifted = Driven(fmus["plant"], "shifted", START)
    got = run_open(delayed, us)
    want = run_open(shifted, np.r_[0.0, 0.0, 0.0, us[:-3]])
    delayed.close()
    shifted.close()
    assert np.array_equal(got, want)
    assert np.abs(got[:, 2]).max() > 0.05  # the paper's W: the input matters


def test_a_fractional_delay_switches_inside_the_step(fmus):
    us = commands(100)
    plant = Driven(fmus["plant"], parameters={**ZERO_W, **START, "delta_a_delay": 0.015})
    rows = run_open(plant, us)
    plant.close()
    u = np.r_[0.0, 0.0, us]  # u[k + 2] is command k; 0 before the first
    x = START["phi0"], START["p0"]
    for k in range(len(us)):  # step k: command k - 2 for its first half, k - 1 for its second
        x = double_integrator(x, [(H / 2, u[k], 0.0), (H / 2, u[k + 1], 0.0)])
        assert rows[k, 2:4] == pytest.approx(x, abs=1e-12)
        assert rows[k, 4] == u[k + 1]


def test_delay_and_limits_over_variable_steps_follow_the_continuous_actuator():
    """The actuator alone, over steps of 10 and 5 ms, against a fine Euler simulation of its equations.

    Delayed by 25 ms and clipped to 3, the target is 0 until 25 ms, then 3, -3 from
    35 ms, 1 from 40 ms, 2 from 45 ms: at 40 rad/s^3 the output ramps 0 -> 0.4 -> 0.2
    -> 0.4 -> 0.6, never reaching a target.
    """
    act = Actuator(limit=3.0, rate=40.0, delay=0.025)
    steps = [(0.01, 5.0), (0.005, -5.0), (0.005, 1.0), (0.01, 2.0), (0.01, 0.0), (0.01, 0.0)]
    state, t, pieces = ActuatorState(), 0.0, []
    for h, u in steps:
        segments, state = act.step(state, t, h, u)
        assert sum(s[0] for s in segments) == pytest.approx(h, abs=1e-15)
        begin = t
        for duration, a0, slope in segments:
            pieces.append((begin, duration, a0, slope))
            begin += duration
        t += h
    assert state.position == pytest.approx(0.6, abs=1e-12)

    def held_command(s: float) -> float:  # the command held from each communication point
        given = [u for t_j, (h, u) in zip(np.cumsum([0.0] + [h for h, _ in steps]), steps) if t_j <= s]
        return given[-1] if given else 0.0

    dt, a, worst = 1e-6, 0.0, 0.0
    grid = np.arange(0.0, t, dt)
    for s in grid:  # a' = R sign(u_s - a), taking at most the gap
        target = min(max(held_command(s - 0.025 + 1e-12), -3.0), 3.0)
        begin, duration, a0, slope = next(p for p in reversed(pieces) if p[0] <= s + 1e-12)
        worst = max(worst, abs(a - (a0 + slope * (s - begin))))
        a += float(np.clip(target - a, -40.0 * dt, 40.0 * dt))
    assert worst < 1e-4  # Euler's error, 40 dt per switch
    with pytest.raises(ValueError, match="is not after the last one"):
        act.step(state, 0.0, 0.01, 0.0)


# ---------------------------------------------------------------------- FMU state and versions
def test_state_restore_and_serialization_continue_identically_with_every_condition_on(fmus):
    excitation = commands(400)
    plant = Driven(fmus["plant"], "a", {**START, **ALL_ON})
    run_closed(plant, 0, 150, excitation)
    saved = plant.get_state()
    blob = plant.serialize(saved)
    want = run_closed(plant, 150, 400, excitation)
    plant.set_state(saved)
    assert np.array_equal(run_closed(plant, 150, 400, excitation), want)
    plant.close()
    fresh = Driven(fmus["plant"], "b", {**START, **ALL_ON})
    fresh.set_state(fresh.deserialize(blob))
    assert np.array_equal(run_closed(fresh, 150, 400, excitation), want)
    fresh.close()
    assert np.abs(want[:, 0] - want[:, 2]).max() > 0.005  # noise is on


def test_fmi3_plant_equals_the_fmi2_plant_with_every_condition_on(fmus, fmus3):
    excitation = commands(400)
    runs = []
    for path in (fmus["plant"], fmus3["plant"]):
        plant = Driven(path, "p", {**START, **ALL_ON})
        runs.append(run_closed(plant, 0, 400, excitation))
        plant.close()
    assert np.array_equal(*runs)


def test_defaults_are_the_paper_plant_bit_for_bit(fmus):
    """Defaults: measured = true state, applied = command, and the same numbers as ``integrate``."""
    us = commands(150)
    plant = Driven(fmus["plant"], parameters=START)
    rows = run_open(plant, us)
    plant.close()
    x = START["phi0"], START["p0"]
    for k, u in enumerate(us):
        x = wing_rock.integrate(wing_rock.PAPER_WEIGHTS, *x, float(u), H)
        assert list(rows[k]) == [*x, *x, u]


# ---------------------------------------------------------------------- validation
@pytest.mark.parametrize("name,value,valid", [
    ("sensor_noise_phi", -0.1, "[0, 1]"), ("sensor_noise_p", float("nan"), "[0, 10]"),
    ("seed", -1, "[0, 2147483647]"), ("delta_a_limit", -1.0, "[0, 1e+06]"),
    ("delta_a_rate_limit", -5.0, "[0, 1e+09]"), ("delta_a_delay", 11.0, "[0, 10]"),
])
def test_invalid_condition_parameters_are_logged_and_every_step_refused(fmus, name, value, valid):
    plant = Driven(fmus["plant"], parameters={name: value})
    errors = [m for status, _, m in plant.messages if status == "error"]
    assert len(errors) == 1 and name in errors[0] and valid in errors[0]
    assert plant.try_step(0.0, H) == "discard"
    plant.close()


def test_a_delay_line_refuses_a_master_that_goes_back_in_time(fmus):
    plant = Driven(fmus["plant"], parameters={"delta_a_delay": 0.02})
    plant.step(0.0, H)
    plant.step(H, H)
    assert plant.try_step(0.0, H) == "discard"  # the FMU's clock refuses it before the delay line
    assert f"refused: the FMU is at t = {2 * H!r} s" in plant.messages[-1][2]
    assert plant.try_step(2 * H, H) == "ok"
    plant.close()


# ---------------------------------------------------------------------- extra (non-wing-rock) term
EXTRA = {"U_sin": 2.0, "U_bump": 3.0}


def _delta_closed_form(W, U_sin, U_bump, phi, p):
    """Delta written out independently of fmu_plant.wing_rock [rad/s^2]."""
    wing = (W[0] + W[1] * phi + W[2] * p + W[3] * np.abs(phi) * p + W[4] * np.abs(p) * p
            + W[5] * phi ** 3)
    return (wing + U_sin * np.sin(2 * phi) * np.cos(p)
            + U_bump * np.exp(-((phi - 0.5) ** 2 + p ** 2) / (2 * 0.3 ** 2)))


@pytest.mark.parametrize("which", ["fmi2", "fmi3"])
def test_extra_term_matches_scipy_of_the_closed_form_in_closed_loop(fmus, fmus3, which):
    """FMU (RK4, h = 0.01 s) against DOP853 (rtol 1e-12) of the closed-form right-hand side, to 1e-6,
    with the stabilising law u = -4 phi - 2 p + excitation held over each step; Delta to 1e-12."""
    from scipy.integrate import solve_ivp

    W = wing_rock.PAPER_WEIGHTS
    x = np.array([0.4, 0.3])
    excitation = 2.0 * np.random.default_rng(5).standard_normal(300)
    plant = Driven((fmus if which == "fmi2" else fmus3)["plant"],
                   parameters={"phi0": x[0], "p0": x[1], **EXTRA})
    worst_x = worst_delta = 0.0
    for k, ex in enumerate(excitation):
        phi, p, delta = plant.get("phi", "p", "Delta")
        worst_x = max(worst_x, float(np.abs(np.array([phi, p]) - x).max()))
        worst_delta = max(worst_delta, abs(delta - _delta_closed_form(W, *EXTRA.values(), phi, p)))
        u = -4.0 * phi - 2.0 * p + ex
        plant.set(delta_a=u)
        plant.step(k * H, H)
        ux = -4.0 * x[0] - 2.0 * x[1] + ex
        x = solve_ivp(lambda t, y: [y[1], ux + _delta_closed_form(W, *EXTRA.values(), y[0], y[1])],
                      (0.0, H), x, method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1]
    plant.close()
    assert worst_x < 1e-6
    assert worst_delta < 1e-12
    # the term acts: it is not negligible next to the wing-rock part along this run
    assert abs(_delta_closed_form(W, *EXTRA.values(), 0.5, 0.0)
               - _delta_closed_form(W, 0.0, 0.0, 0.5, 0.0)) > 2.0


def test_without_the_extra_term_the_uncertainty_is_the_paper_expression_bit_for_bit():
    """U_sin = U_bump = 0 passes six weights, whose Delta is the paper's expression exactly."""
    from fmu_plant.plant_behaviour import VARIABLES, uncertainty_weights

    defaults = {v.name: v.start for v in VARIABLES if v.causality == "parameter"}
    assert uncertainty_weights(defaults) == wing_rock.PAPER_WEIGHTS
    assert len(uncertainty_weights({**defaults, "U_bump": 1.0})) == 8
    W = wing_rock.PAPER_WEIGHTS
    for phi, p in np.random.default_rng(2).standard_normal((200, 2)):
        phi, p = float(phi), float(p)
        assert wing_rock.uncertainty(W, phi, p) == (W[0] + W[1] * phi + W[2] * p + W[3] * abs(phi) * p
                                                    + W[4] * abs(p) * p + W[5] * phi * phi * phi)
