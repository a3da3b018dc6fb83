"""Closed-loop co-simulations of the paper scenario through both FMUs and the master."""
from __future__ import annotations

import numpy as np
import pytest

from cosim.inprocess import StepRefused, run_inprocess
from cosim.system import closed_loop
from tests.interop import jacobi_loop
from fmu_common.scenarios import Scenario, get_scenario
from fmu_controller.config import ControllerConfig
from fmu_controller.controller import build_controller

PAPER = get_scenario("paper")
H = 0.01


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


@pytest.fixture(scope="module")
def runs(fmus):
    """Gauss-Seidel co-simulations of the paper scenario for the three first modes."""
    out = {}
    for name, params in {"baseline": {"mode": "baseline"},
                         "mrac": {"mode": "mrac", "basis": "wing_rock"},
                         "rbf": {"mode": "mrac", "basis": "rbf"}}.items():
        out[name] = closed_loop(fmus, PAPER, params).run(PAPER.stop_time, H)
    return out


def test_oracle_mrac_tracks_at_least_5x_better_than_baseline(runs):
    base = rms(runs["baseline"]["plant.phi"] - runs["baseline"]["controller.phi_m"])
    mrac = rms(runs["mrac"]["plant.phi"] - runs["mrac"]["controller.phi_m"])
    assert base > 0.2  # the wing rock really hurts the linear controller
    assert mrac < base / 5


def test_rbf_mrac_is_clearly_better_than_baseline(runs):
    base = rms(runs["baseline"]["controller.e_phi"])
    assert rms(runs["rbf"]["controller.e_phi"]) < base / 3


def test_oracle_mrac_estimate_follows_delta_after_excitation(runs):
    d = runs["mrac"]
    late = d["time"] >= 50.0
    err = rms(d["controller.u_ad"][late] - d["plant.Delta"][late])
    assert err < 0.2 * rms(d["plant.Delta"][late])


def test_recorded_error_equals_state_minus_reference(runs):
    d = runs["mrac"]
    assert np.array_equal(d["controller.e_phi"], d["plant.phi"] - d["controller.phi_m"])
    assert d["time"][-1] == pytest.approx(100.0) and len(d["time"]) == 10001


@pytest.mark.parametrize("params", [{"mode": "mrac"}, {"mode": "mrac", "basis": "rbf"}])
def test_fmu_cosimulation_equals_the_inprocess_loop_bit_for_bit(runs, params):
    """One controller core: through FMI or in-process, the same numbers."""
    key = "rbf" if params.get("basis") == "rbf" else "mrac"
    data, _ = run_inprocess(PAPER, H, params)
    for col in ("plant.phi", "plant.p", "controller.delta_a", "controller.u_ad", "controller.phi_m"):
        assert np.array_equal(runs[key][col], data[col]), col


def test_jacobi_differs_from_gauss_seidel_exactly_by_one_step_of_delay(fmus, runs):
    jac = closed_loop(fmus, PAPER, {"mode": "mrac"}, algorithm="jacobi").run(PAPER.stop_time, H)
    gs = runs["mrac"]
    ref = jacobi_loop(PAPER, H, {"mode": "mrac"})  # u_k = g(x_{k-1}, r_{k-1}), u_0 = g(x_0, r_0)
    assert np.abs(jac["plant.phi"] - ref[:, 0]).max() < 1e-12
    assert np.abs(jac["controller.delta_a"] - ref[:, 2]).max() < 1e-12
    # and the delay is a small perturbation of the Gauss-Seidel run
    diff = np.abs(jac["plant.phi"] - gs["plant.phi"]).max()
    assert 0 < diff < 0.05
    assert jac.metadata["algorithm"] == "jacobi" and gs.metadata["algorithm"] == "gauss-seidel"


def test_a_step_the_controller_refuses_stops_the_inprocess_loop_with_its_message():
    """A command of 1e308 rad from t = 0.5 s drives the loop to non-finite values: the
    controller refuses the step (as its FMU returns Discard) and the run stops there."""
    wild = Scenario("wild", "", 1.0, (0.0, 0.0), ((0.5, 1.0, 1e308),))
    with pytest.raises(StepRefused, match=r"refused the step at t = 0\.51 s: .* non-finite") as err:
        run_inprocess(wild, H, {"mode": "mrac"})
    data = err.value.data
    assert len(data) == 52 and data["time"][-1] == pytest.approx(0.51)
    assert np.isfinite(data["plant.phi"][:-1]).all() and np.isnan(data["plant.phi"][-1])


def test_advance_refuses_a_non_finite_measurement_and_keeps_its_state():
    core = build_controller(ControllerConfig(mode="mrac"))
    core.advance(0.1, 0.2, 0.0, H)
    before = core.get_state()
    problem = core.advance(float("nan"), 0.2, 0.0, H)
    assert problem is not None and "non-finite" in problem and "phi = nan" in problem
    after = core.get_state()
    assert np.array_equal(after["W"], before["W"]) and np.array_equal(after["x_m"], before["x_m"])
    assert after["time"] == before["time"]
