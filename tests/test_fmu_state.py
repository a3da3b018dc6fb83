"""fmi2Get/SetFMUstate, (de)serialisation, reset and independent instances, through fmpy."""
from __future__ import annotations

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from fmu_common.scenarios import get_scenario
from fmu_controller.modes import DEEP_MODES
from tests.fmi_driver import Driven

pytestmark = pytest.mark.slow  # long co-simulations saved and restored

PAPER = get_scenario("paper")
H = 0.01
OUTS = ("delta_a", "u_ad", "u_ad_std", "phi_m", "p_m", "W_norm", "W_1", "W_6")


class Loop:
    """Controller + plant stepped in Gauss-Seidel order by hand, recording outputs."""

    def __init__(self, fmus, controller_params, name=""):
        self.ctrl = Driven(fmus["controller"], f"controller{name}", controller_params)
        self.plant = Driven(fmus["plant"], f"plant{name}", {"phi0": PAPER.x0[0], "p0": PAPER.x0[1]})
        self.k = 0

    def run(self, until: float) -> np.ndarray:
        rows = []
        while self.k * H < until - 1e-9:
            t = self.k * H
            phi, p = self.plant.get("phi", "p")
            self.ctrl.set(phi=phi, p=p, r=PAPER.command(t))
            outs = self.ctrl.get(*OUTS)
            self.plant.set(delta_a=outs[0])
            rows.append([phi, p, *outs])
            self.ctrl.step(t, H)
            self.plant.step(t, H)
            self.k += 1
        return np.array(rows)

    def get_state(self):
        return self.ctrl.fmu.getFMUstate(), self.plant.fmu.getFMUstate(), self.k

    def set_state(self, saved):
        self.ctrl.fmu.setFMUstate(saved[0])
        self.plant.fmu.setFMUstate(saved[1])
        self.k = saved[2]

    def close(self):
        self.ctrl.close()
        self.plant.close()


#: A small S-DMRAC network that trains every 2 s, so the windows below include training rounds.
SMALL_SDMRAC = {"mode": "sdmrac", "hidden_sizes": "16,16", "features": 6, "train_interval": 2.0}


@pytest.mark.parametrize("params", [{"mode": "mrac"}, {"mode": "mrac", "basis": "rbf"}, SMALL_SDMRAC,
                                    {**SMALL_SDMRAC, "trainer": "async", "train_lag": 1.5}])
def test_restore_at_30s_replays_30_to_60s_identically(fmus, params):
    """Training is deterministic with either trainer (async rounds are swapped in at a fixed
    simulated time), so a replay is bit-identical; at 30 s an async round is in flight."""
    loop = Loop(fmus, params)
    loop.run(30.0)
    saved = loop.get_state()
    first = loop.run(60.0)
    loop.set_state(saved)
    second = loop.run(60.0)
    loop.close()
    assert len(first) == 3000 and np.array_equal(first, second)
    assert np.ptp(first[:, 2]) > 0.5  # the window has real activity (the -1 rad step at 60 s is excluded)


@pytest.mark.parametrize("mode", DEEP_MODES)
def test_state_saved_one_step_before_a_swap_continues_identically_across_it(fmus, mode):
    """The swap at t = 4 s (features and the refitted W) is a function of the saved state."""
    loop = Loop(fmus, {**SMALL_SDMRAC, "mode": mode})
    loop.run(3.99)
    saved = loop.get_state()
    first = loop.run(4.5)
    loop.set_state(saved)
    second = loop.run(4.5)
    loop.close()
    assert len(first) == 51 and np.array_equal(first, second)
    assert np.ptp(first[:, 7]) > 0  # |W| changes within the window


@pytest.mark.parametrize("params", [{"mode": "mrac"}, SMALL_SDMRAC])
def test_serialized_state_continues_identically_in_a_fresh_instance(fmus, params):
    loop = Loop(fmus, params)
    loop.run(30.0)
    blobs = [f.fmu.serializeFMUstate(f.fmu.getFMUstate()) for f in (loop.ctrl, loop.plant)]
    reference = loop.run(60.0)
    loop.close()
    fresh = Loop(fmus, params, name="2")
    for f, blob in zip((fresh.ctrl, fresh.plant), blobs):
        f.fmu.setFMUstate(f.fmu.deSerializeFMUstate(blob))
    fresh.k = 3000
    assert np.array_equal(fresh.run(60.0), reference)
    fresh.close()


def test_foreign_state_bytes_are_refused_without_breaking_the_instance(fmus):
    loop = Loop(fmus, {"mode": "mrac"})
    loop.run(1.0)
    with pytest.raises(FMICallException, match="status 3"):
        loop.ctrl.fmu.deSerializeFMUstate(b'{"format": "something else"}')
    after = loop.run(2.0)
    assert np.all(np.isfinite(after)) and len(after) == 100
    loop.close()


def test_two_loops_in_one_process_are_independent(fmus):
    """Interleaved stepping of two controller/plant pairs equals two separate runs."""
    a_params, b_params = {"mode": "mrac"}, {"mode": "mrac", "basis": "rbf", "Gamma": 5.0}
    alone_a = Loop(fmus, a_params, "a0")
    ref_a = alone_a.run(20.0)
    alone_a.close()
    alone_b = Loop(fmus, b_params, "b0")
    ref_b = alone_b.run(20.0)
    alone_b.close()
    a, b = Loop(fmus, a_params, "a"), Loop(fmus, b_params, "b")
    parts_a, parts_b = [], []
    for until in np.arange(1.0, 20.5, 1.0):
        parts_a.append(a.run(until))
        parts_b.append(b.run(until))
    assert np.array_equal(np.vstack(parts_a), ref_a)
    assert np.array_equal(np.vstack(parts_b), ref_b)
    a.close()
    b.close()


def test_reset_returns_to_the_initial_state(fmus):
    loop = Loop(fmus, {"mode": "mrac"})
    first = loop.run(10.0)
    for f, params in ((loop.ctrl, {"mode": "mrac"}), (loop.plant, {"phi0": PAPER.x0[0], "p0": PAPER.x0[1]})):
        f.fmu.reset()
        f.fmu.setupExperiment(startTime=0.0)
        f.set(**params)
        f.fmu.enterInitializationMode()
        f.fmu.exitInitializationMode()
    loop.k = 0
    assert np.array_equal(loop.run(10.0), first)
    loop.close()
