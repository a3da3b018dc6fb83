"""The command FMU reproduces the master's command source exactly, in the FMU and in the loop."""
from __future__ import annotations

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from cosim.master import CoSimulation, MasterError, SimulationError
from cosim.system import CONNECTIONS, closed_loop
from fmu_common.scenarios import SCENARIOS, get_scenario
from tests.fmi_driver import Driven

PAPER = get_scenario("paper")
H = 0.01


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_r_equals_scenario_command_at_every_communication_point(fmus, name):
    scenario = SCENARIOS[name]
    fmu = Driven(fmus["command"], parameters={"scenario": name})
    n = round(scenario.stop_time / H)
    try:
        got = [fmu.get("r")[0]]
        for k in range(n):
            fmu.step(k * H, H)
            got.append(fmu.get("r")[0])
    finally:
        fmu.close()
    want = [scenario.command(k * H) for k in range(n + 1)]
    assert got == want
    assert len(set(got)) == len({v for *_, v in scenario.segments} | {0.0})  # every level reached


def test_r_starts_at_the_command_of_the_experiment_start_time(fmus):
    fmu = Driven(fmus["command"], parameters={"scenario": "paper"}, start_time=20.0)
    try:
        assert fmu.get("r") == [1.0]
        fmu.step(20.0, 20.0)
        assert fmu.get("r") == [0.0]  # r(40) = 0: the +1 rad segment is [20, 40)
    finally:
        fmu.close()


@pytest.mark.parametrize("version", [2, 3])
def test_scenario_start_moves_the_scenario_on_the_hosts_time_axis(fmus, fmus3, version):
    """r(t) = r_paper(t - scenario_start): from t0 = 100 s with scenario_start = 100 s the FMU
    plays the paper scenario as a run from 0 does, at every communication point."""
    fmu = Driven((fmus if version == 2 else fmus3)["command"], start_time=100.0,
                 parameters={"scenario": "paper", "scenario_start": 100.0})
    n = round(PAPER.stop_time / H)
    try:
        got = [fmu.get("r")[0]]
        for k in range(n):
            fmu.step(100.0 + k * H, H)
            got.append(fmu.get("r")[0])
    finally:
        fmu.close()
    assert got == [PAPER.command(k * H) for k in range(n + 1)]


def test_unknown_scenario_name_is_refused_with_the_valid_names(fmus):
    with pytest.raises(MasterError, match=r"instance 'command': scenario = 'nope' is not valid; "
                                          r"expected one of paper, steps, regulation"):
        CoSimulation({"command": fmus["command"]}, parameters={"command": {"scenario": "nope"}})


def test_out_of_range_scenario_code_fails_initialization_with_the_codes(fmus):
    sim = CoSimulation({"command": fmus["command"]}, parameters={"command": {"scenario": 3}})
    with pytest.raises(SimulationError, match=r"command failed .* during initialize: .*"
                                              r"scenario = 3 is out of range; valid range one of the "
                                              r"codes 0 = paper, 1 = steps, 2 = regulation"):
        sim.run(1.0, H)


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_loop_with_the_command_fmu_is_bit_identical_to_the_source_version(fmus, algorithm):
    source = closed_loop(fmus, PAPER, {"mode": "mrac"}, algorithm=algorithm).run(PAPER.stop_time, H)
    fmu = closed_loop(fmus, PAPER, {"mode": "mrac"}, algorithm=algorithm,
                      command_fmu=True).run(PAPER.stop_time, H)
    assert set(fmu.columns) == set(source.columns)
    for col in source.columns:
        assert np.array_equal(fmu[col], source[col]), col
    assert source["command.r"].max() == 1.0 and source["command.r"].min() == -1.0


def test_position_of_the_command_fmu_in_the_order_does_not_matter(fmus):
    """r has no inputs: at t_k it is r(t_k) whether the FMU is visited first or last."""
    def run(order):
        sim = CoSimulation(fmus, connections=CONNECTIONS, order=order,
                           parameters={"command": {"scenario": "paper"}, "controller": {"mode": "mrac"},
                                       "plant": {"phi0": PAPER.x0[0], "p0": PAPER.x0[1]}})
        return sim.run(30.0, H)

    first = run(["command", "controller", "plant"])
    last = run(["controller", "plant", "command"])
    for col in first.columns:
        assert np.array_equal(first[col], last[col]), col


def test_fmpy_validate_reports_no_problems(fmus):
    assert validate_fmu(str(fmus["command"])) == []
