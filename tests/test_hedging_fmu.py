"""Pseudo-control hedging through the FMUs: bad inputs, FMU state, FMI 3.0, the master's loop."""
from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.experiments.metrics import unhedged_reference
from cosim.inprocess import run_inprocess
from cosim.system import closed_loop
from fmu_common.actuator import Actuator
from fmu_common.scenarios import get_scenario
from tests.fmi_driver import INIT_ERROR, Driven

pytestmark = pytest.mark.slow  # co-simulations through the FMUs

PAPER = get_scenario("paper")
H = 0.01
#: An actuator that acts on the paper run: a position and rate limit and a delay of 3 steps.
PLANT_ACTUATOR = {"delta_a_limit": 3.0, "delta_a_rate_limit": 20.0, "delta_a_delay": 0.03}
OUTS = ("delta_a", "delta_a_cmd", "hedge", "u_ad", "phi_m", "p_m", "e_phi", "W_norm")


class Loop:
    """Controller + plant in Gauss-Seidel order by hand, the plant's actuator output fed back."""

    def __init__(self, fmus, controller, plant=PLANT_ACTUATOR, name="", connect=True):
        self.ctrl = Driven(fmus["controller"], f"controller{name}", controller)
        self.plant = Driven(fmus["plant"], f"plant{name}",
                            {"phi0": PAPER.x0[0], "p0": PAPER.x0[1], **plant})
        self.connect = connect
        self.k = 0

    def step(self) -> tuple[list[float], str]:
        t = self.k * H
        phi, p, applied = self.plant.get("phi", "p", "delta_a_applied")
        self.ctrl.set(phi=phi, p=p, r=PAPER.command(t))
        if self.connect:
            self.ctrl.set(delta_a_applied=applied)
        outs = self.ctrl.get(*OUTS)
        status = self.ctrl.try_step(t, H)
        if status == "ok":
            self.plant.set(delta_a=outs[0])
            assert self.plant.try_step(t, H) == "ok"
            self.k += 1
        return [phi, p, applied, *outs], status

    def run(self, until: float) -> np.ndarray:
        rows = []
        while self.k * H < until - 1e-9:
            row, status = self.step()
            assert status == "ok", self.ctrl.messages[-1]
            rows.append(row)
        return np.array(rows)

    def close(self):
        self.ctrl.close()
        self.plant.close()


MEASURED = {"mode": "mrac", "Gamma": 100.0, "hedging": "measured", "delta_a_rate_limit": 20.0}
MODELLED = {"mode": "mrac", "Gamma": 100.0, "hedging": "model", **PLANT_ACTUATOR}


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e9])
def test_a_bad_applied_input_is_discarded_by_name_and_leaves_the_state_untouched(fmus, bad):
    loop, ref = Loop(fmus, MEASURED), Loop(fmus, MEASURED, name="ref")
    loop.run(25.0)
    ref.run(25.0)
    held = loop.ctrl.get(*OUTS)
    loop.ctrl.set(delta_a_applied=bad)
    assert loop.ctrl.get(*OUTS) == held  # outputs held at their last valid values
    assert loop.ctrl.try_step(25.0, H) == "discard"
    status, category, text = loop.ctrl.messages[-1]
    assert (status, category) == ("discard", "logStatusDiscard")
    assert f"input delta_a_applied = {bad!r}" in text
    assert np.array_equal(loop.run(30.0), ref.run(30.0))  # the retried step and the rest
    loop.close()
    ref.close()


def test_measured_hedging_without_the_applied_input_refuses_to_step_until_it_is_set(fmus):
    loop = Loop(fmus, MEASURED, connect=False)
    _, status = loop.step()
    assert status == "discard"
    assert "hedging = measured but the input delta_a_applied was never set" in loop.ctrl.messages[-1][2]
    loop.connect = True
    ref = Loop(fmus, MEASURED, name="ref")
    assert np.array_equal(loop.run(2.0), ref.run(2.0))  # nothing happened before it was set
    loop.close()
    ref.close()
    model = Loop(fmus, MODELLED, connect=False)  # model hedging needs no input
    assert len(model.run(1.0)) == 100
    model.close()


@pytest.mark.parametrize("name", ["delta_a_limit", "delta_a_rate_limit", "delta_a_delay"])
def test_a_negative_actuator_parameter_is_an_initialization_error_naming_it(fmus, name):
    ctrl = Driven(fmus["controller"], "c", {"mode": "mrac", name: -1.0})
    assert ctrl.init_status == INIT_ERROR
    assert any(s == "error" and f"{name} = -1" in text for s, _, text in ctrl.messages)
    assert ctrl.try_step(0.0, H) == "discard"
    ctrl.close()


# ---------------------------------------------------------------- FMU state
@pytest.mark.parametrize("controller", [MEASURED, MODELLED], ids=["measured", "model"])
def test_fmu_state_with_hedging_replays_identically(fmus, controller):
    """At 20.1 s the actuator is saturated and the delay line holds commands (plant and, with
    ``model``, the controller's own model): both are part of the state."""
    loop = Loop(fmus, controller)
    loop.run(20.1)
    saved = loop.ctrl.fmu.getFMUstate(), loop.plant.fmu.getFMUstate(), loop.k
    blobs = [f.fmu.serializeFMUstate(s) for f, s in zip((loop.ctrl, loop.plant), saved[:2])]
    first = loop.run(30.0)
    assert np.abs(first[:, 5]).max() > 1.0  # the hedge acts in the window
    loop.ctrl.fmu.setFMUstate(saved[0])
    loop.plant.fmu.setFMUstate(saved[1])
    loop.k = saved[2]
    assert np.array_equal(loop.run(30.0), first)
    loop.close()
    fresh = Loop(fmus, controller, name="fresh")
    for f, blob in zip((fresh.ctrl, fresh.plant), blobs):
        f.fmu.setFMUstate(f.fmu.deSerializeFMUstate(blob))
    fresh.k = saved[2]
    assert np.array_equal(fresh.run(30.0), first)
    fresh.close()


# ---------------------------------------------------------------- the master's loop
def _master(fmus, controller, plant=PLANT_ACTUATOR, stop=40.0):
    return closed_loop(fmus, PAPER, controller, plant).run(stop, H).data


@pytest.mark.parametrize("controller", [MEASURED, MODELLED], ids=["measured", "model"])
def test_the_fmu_loop_equals_the_inprocess_loop_with_the_same_actuator(fmus, controller):
    fmu = _master(fmus, controller)
    data, _ = run_inprocess(PAPER, H, controller, stop_time=40.0,
                            actuator=Actuator(3.0, 20.0, 0.03))
    for name in ("controller.delta_a", "controller.hedge", "controller.phi_m", "plant.phi",
                 "plant.delta_a_applied"):
        assert np.array_equal(fmu[name], data[name]), name
    assert np.abs(fmu["controller.hedge"]).max() > 1.0
    rms = np.sqrt(np.mean((fmu["plant.phi"] - unhedged_reference(fmu, 2.0, 0.5, H)) ** 2))
    assert rms < 0.04


def test_fmi3_equals_fmi2_with_hedging(fmus, fmus3):
    for controller in (MEASURED, MODELLED):
        runs = [_master(f, controller, stop=25.0) for f in (fmus, fmus3)]
        assert np.abs(runs[0]["controller.hedge"]).max() > 1.0
        for name in runs[0].dtype.names:
            assert np.array_equal(runs[0][name], runs[1][name]), name
