"""The master rejects bad system descriptions clearly and always releases its instances."""
from __future__ import annotations

import numpy as np
import pytest

from cosim.master import CoSimulation, MasterError, SimulationError
from cosim.system import CONNECTIONS, closed_loop
from fmu_common.scenarios import get_scenario

PAPER = get_scenario("paper")


def _system(fmus, connections=CONNECTIONS, **kw):
    return CoSimulation({"controller": fmus["controller"], "plant": fmus["plant"]},
                        connections=connections, sources={"command.r": PAPER.command},
                        order=["controller", "plant"], **kw)


def test_unknown_variable_names_are_rejected(fmus):
    bad = [c if c[1] != "plant.delta_a" else ("controller.delta_aa", "plant.delta_a") for c in CONNECTIONS]
    with pytest.raises(MasterError, match="instance 'controller' has no variable 'delta_aa'.*outputs: delta_a"):
        _system(fmus, bad)
    with pytest.raises(MasterError, match="unknown instance 'plnt'"):
        _system(fmus, [*CONNECTIONS[:3], ("controller.delta_a", "plnt.delta_a")])
    with pytest.raises(MasterError, match="has no variable 'Gama'"):
        _system(fmus, parameters={"controller": {"Gama": 3.0}})


def test_unconnected_inputs_are_rejected(fmus):
    with pytest.raises(MasterError, match="input 'plant.delta_a' is not connected"):
        _system(fmus, [c for c in CONNECTIONS if c[1] != "plant.delta_a"])


def test_outputs_cannot_feed_outputs_and_inputs_cannot_be_connected_twice(fmus):
    with pytest.raises(MasterError, match="has causality output, expected input"):
        _system(fmus, [*CONNECTIONS, ("plant.phi", "controller.delta_a")])
    with pytest.raises(MasterError, match="connected twice"):
        _system(fmus, [*CONNECTIONS, ("plant.p", "controller.phi")])


def test_missing_fmu_file_is_rejected(fmus, tmp_path):
    with pytest.raises(MasterError, match="not found"):
        CoSimulation({"plant": tmp_path / "nope.fmu"})


def test_unknown_algorithm_is_rejected(fmus):
    with pytest.raises(MasterError, match="unknown algorithm 'seidel'"):
        _system(fmus, algorithm="seidel")


def test_step_size_must_divide_the_horizon(fmus):
    with pytest.raises(MasterError, match="whole multiple"):
        _system(fmus).run(1.0, 0.3)


def test_invalid_parameter_fails_at_initialization_with_the_fmu_message(fmus):
    sim = closed_loop(fmus, PAPER, {"mode": "mrac", "Gamma": -1.0})
    with pytest.raises(SimulationError, match=r"controller failed at t = 0 s during initialize: "
                                              r".*Gamma = -1.0 is out of range"):
        sim.run(1.0, 0.01)


def test_failure_mid_run_keeps_recorded_rows_and_frees_instances(fmus):
    # A huge command drives the plant out of its validity bound: the plant refuses the step.
    sim = closed_loop(fmus, PAPER, {"mode": "baseline", "kr": 4e5})
    with pytest.raises(SimulationError) as info:
        sim.run(30.0, 0.01)
    err = info.value
    assert "plant failed at t = 20" in str(err) and "validity bound" in str(err)
    rows = err.result.data
    assert 1990 < len(rows) < 2100 and np.all(np.isfinite(rows["plant.phi"]))
    assert "failure" in err.result.metadata
    # the instances were freed: the same system runs again in the same process
    ok = closed_loop(fmus, PAPER, {"mode": "baseline"}).run(1.0, 0.01)
    assert len(ok.data) == 101


def test_record_every_keeps_a_subsample_of_the_same_trajectory(fmus):
    full = closed_loop(fmus, PAPER, {"mode": "mrac"}).run(10.0, 0.01)
    thin = closed_loop(fmus, PAPER, {"mode": "mrac"}).run(10.0, 0.01, record_every=7)
    assert len(thin.data) == len(range(0, 1001, 7)) + 1  # plus the final point
    assert np.array_equal(thin.data[:-1], full.data[::7])
    assert np.array_equal(thin.data[-1], full.data[-1])
    assert len(thin.timings["doStep.controller"]) == 1000 and np.all(thin.timings["exchange"] > 0)
    with pytest.raises(MasterError, match="record_every"):
        closed_loop(fmus, PAPER, {"mode": "mrac"}).run(1.0, 0.01, record_every=0)


def test_result_files_are_written_atomically_with_ordinary_permissions(tmp_path):
    import os
    import stat

    from cosim.results import atomic_write_text

    path = atomic_write_text(tmp_path / "a.txt", "x")
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]  # no temporary file left behind
