"""The plant's trajectory, bit for bit where the arithmetic is the reference's, else to tolerance.

* The integrator's inline substep (the paper's six weights) against the reference loop of
  :func:`fmu_plant.wing_rock._step_with_kinks` (``_rk4`` on ``derivative``): the same bits.
* The sensor noise drawn ahead in blocks against numpy's generator drawing one pair at a
  time: the same pairs, and the same generator state in an FMU state.
* The plant FMU with every realistic condition on (position and rate limit, a delay that is
  not a whole step, sensor noise), closed on its measured outputs with random excitation,
  against an independent computation: the actuator's output in continuous time from the
  commands it was given, the wing-rock dynamics by scipy's DOP853 over the pieces of that
  output, the noise from numpy's generator.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fmu_common.regressor import wing_rock_regressor
from fmu_plant import wing_rock
from fmu_plant.sensor_noise import BLOCK, SensorNoise
from tests.fmi_driver import Driven

H = 0.01
LIMIT, RATE, DELAY = 3.0, 100.0, 0.025
NOISE = {"sensor_noise_phi": 0.002, "sensor_noise_p": 0.01, "seed": 11}


def reference_integrate(W, phi, p, u0, h, max_step=wing_rock.DEFAULT_MAX_STEP, slope=0.0):
    """The loop :func:`wing_rock.integrate` documents, on the reference substep."""
    n = max(1, math.ceil(h / max_step - 1e-9))
    dt = h / n
    for j in range(n):
        u = u0 + slope * (j * dt) if slope else u0
        phi, p = wing_rock._step_with_kinks(W, phi, p, u, slope, dt)
    return phi, p


def test_the_inline_substep_is_the_reference_substep_bit_for_bit():
    rng = np.random.default_rng(5)
    crossings = 0
    for trial in range(3000):
        W = tuple(float(w) for w in np.array(wing_rock.PAPER_WEIGHTS) * (1.0 + rng.standard_normal(6)))
        phi, p = (float(v) for v in 0.05 * rng.standard_normal(2))
        u = float(5.0 * rng.standard_normal())
        slope = 0.0 if trial % 3 else float(100.0 * rng.standard_normal())
        h = float(rng.choice([0.01, 0.013, 0.002, 0.05]))
        max_step = float(rng.choice([wing_rock.DEFAULT_MAX_STEP, 1e-3, 0.1]))
        got = wing_rock.integrate(W, phi, p, u, h, max_step, slope)
        assert got == reference_integrate(W, phi, p, u, h, max_step, slope)  # == on floats: the bits
        crossings += (phi > 0) != (got[0] > 0) or (p > 0) != (got[1] > 0)
    assert crossings > 300, "the substeps must cross the kinks of |phi| and |p|"


def test_noise_drawn_ahead_is_numpys_sequence_and_state_pair_by_pair():
    one_at_a_time = np.random.default_rng(3)
    noise = SensorNoise(0.1, 0.2, 3)  # draws the pair of the first communication point
    for k in range(2 * BLOCK + 5):
        assert noise.z == tuple(one_at_a_time.standard_normal(2).tolist())
        assert noise.state()["rng"] == one_at_a_time.bit_generator.state
        if k in (0, BLOCK - 1, BLOCK, BLOCK + 3):  # a restored copy goes on with the same pairs
            copy = SensorNoise(0.1, 0.2, 3)
            copy.restore(noise.state())
            ahead = np.random.default_rng()
            ahead.bit_generator.state = one_at_a_time.bit_generator.state
            for _ in range(BLOCK + 2):
                copy.advance()
                assert copy.z == tuple(ahead.standard_normal(2).tolist())
        noise.advance()


def actuator_pieces(commands, h, limit, rate, delay, stop):
    """The ideal actuator's output over ``[0, stop]`` in continuous time: pieces ``(start, end,
    a0, slope)``.  The target is the clipped command given last at least ``delay`` before (0
    before the first); between its switches the output ramps toward it at ``+-rate`` and holds."""
    switches = [k * h + delay for k in range(len(commands))]
    bounds = [0.0] + [s for s in switches if s < stop] + [stop]
    pieces, a = [], 0.0
    for i, (start, end) in enumerate(zip(bounds[:-1], bounds[1:])):
        target = 0.0 if i == 0 else float(np.clip(commands[i - 1], -limit, limit))
        reach = start + abs(target - a) / rate
        if reach >= end:
            slope = math.copysign(rate, target - a)
            pieces.append((start, end, a, slope))
            a += slope * (end - start)
        else:
            if reach > start:
                pieces.append((start, reach, a, math.copysign(rate, target - a)))
            pieces.append((reach, end, target, 0.0))
            a = target
    return pieces


def wing_rock_over(pieces, x0, W, times):
    """``(phi, p)`` at ``times`` of ``phi_dot = p``, ``p_dot = a(t) + W . Phi(phi, p)``, by DOP853
    piece by piece (the input is smooth on each)."""
    cuts = sorted({*times, *(s for s, _, _, _ in pieces), *(e for _, e, _, _ in pieces)})
    x, out = np.array(x0, float), {0.0: tuple(x0)}
    for begin, end in zip(cuts[:-1], cuts[1:]):
        if end - begin <= 0.0:
            continue
        start, _, a0, slope = next(q for q in reversed(pieces) if q[0] <= begin + 1e-15)
        sol = solve_ivp(lambda t, y: [y[1], a0 + slope * (t - start)
                                      + float(np.dot(W, wing_rock_regressor(y[0], y[1])))],
                        (begin, end), x, method="DOP853", rtol=1e-12, atol=1e-14)
        x = sol.y[:, -1]
        out[end] = tuple(x)
    return np.array([out[t] for t in times])


def test_plant_fmu_with_every_condition_on_follows_an_independent_computation(fmus):
    n = 400
    rng = np.random.default_rng(8)  # levels of alternating sign held for 0.2 s, plus white excitation
    levels = 1.5 * (-1.0) ** np.arange(n // 20) * (1.0 + rng.uniform(size=n // 20))
    excitation = np.repeat(levels, 20) + 1.5 * rng.standard_normal(n)
    x0 = (0.1, -0.2)
    plant = Driven(fmus["plant"], parameters={"phi0": x0[0], "p0": x0[1], "delta_a_limit": LIMIT,
                                              "delta_a_rate_limit": RATE, "delta_a_delay": DELAY,
                                              **NOISE})
    names = ("phi", "p", "phi_true", "p_true", "Delta", "delta_a_applied")
    rows, commands = [plant.get(*names)], []
    for k in range(n):
        phi, p = rows[-1][:2]
        commands.append(-1.0 - 4.0 * phi - 3.0 * p + float(excitation[k]))
        plant.set(delta_a=commands[-1])
        plant.step(k * H, H)
        rows.append(plant.get(*names))
    plant.close()
    rows = np.array(rows)
    times = [k * H for k in range(n + 1)]

    pieces = actuator_pieces(commands, H, LIMIT, RATE, DELAY, times[-1])
    applied = [next(a0 + s * (t - b) for b, e, a0, s in pieces if b <= t <= e) for t in times]
    assert rows[:, 5] == pytest.approx(applied, abs=1e-12)
    ramping = sum(s != 0.0 for _, _, _, s in pieces)
    clipped = sum(abs(u) > LIMIT for u in commands)
    assert ramping > 50 and clipped > 20, "the rate and the position limit must act"

    truth = wing_rock_over(pieces, x0, wing_rock.PAPER_WEIGHTS, times)
    assert np.abs(rows[:, 2:4] - truth).max() < 3e-8  # RK4 at 5 ms: 1e-8 (1e-11 at 1 ms: 4th order)
    assert np.count_nonzero(np.diff(np.sign(rows[:, 2:4]), axis=0)) > 12, "the kinks must be crossed"

    z = np.random.default_rng(NOISE["seed"]).standard_normal((n + 1, 2))  # one pair per point
    assert np.array_equal(rows[:, 0], rows[:, 2] + NOISE["sensor_noise_phi"] * z[:, 0])
    assert np.array_equal(rows[:, 1], rows[:, 3] + NOISE["sensor_noise_p"] * z[:, 1])
    delta = [float(np.dot(wing_rock.PAPER_WEIGHTS, wing_rock_regressor(phi, p))) for phi, p in rows[:, 2:4]]
    assert rows[:, 4] == pytest.approx(delta, rel=1e-13, abs=1e-13)
