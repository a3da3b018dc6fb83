"""`sdmrac sweep FILE.toml`: validation, expansion, a failing and a diverging point among good ones."""
from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
import pytest

from cosim.experiments.store import RunStore
from cosim.experiments.sweep import SweepFileError, load_sweep, plan_sweep
from cosim.master import SimulationError
from cosim.system import closed_loop
from fmu_common.scenarios import get_scenario
from fmu_plant.wing_rock import PAPER_WEIGHTS
import cosim.cli


@pytest.fixture
def sdmrac():
    """Exit code of ``sdmrac ARGS`` through the CLI's own main (output goes to capsys)."""
    return lambda *args: cosim.cli.main([str(a) for a in args])


def test_grid_expands_to_the_cartesian_product_and_deterministic_modes_run_one_seed():
    plan = plan_sweep({"modes": ["mrac", "sdmrac"], "seeds": 3, "Gamma": [1, 10.0],
                       "W_scale": [1.0, 2.0], "step_size": 0.02, "stop_time": 10.0,
                       "controller": {"features": 8}, "plant": {"phi0": 0.1}})
    assert len(plan.specs) == 2 * 2 * 1 + 2 * 2 * 3  # mrac: seed 0 only
    assert [s.seed for s in plan.specs if s.mode == "mrac"] == [0, 0, 0, 0]
    assert sorted({s.seed for s in plan.specs if s.mode == "sdmrac"}) == [0, 1, 2]
    first = plan.specs[0]
    assert dict(first.controller) == {"Gamma": 1.0, "features": 8}
    assert (first.step_size, first.stop_time, dict(first.plant)) == (0.02, 10.0, {"phi0": 0.1})
    assert {(dict(s.controller)["Gamma"], s.W_scale) for s in plan.specs} == \
        {(1.0, 1.0), (1.0, 2.0), (10.0, 1.0), (10.0, 2.0)}


@pytest.mark.parametrize("text,fragment", [
    ('modes = ["mrac"]\ngama = 3', "unknown key(s) gama"),
    ('modes = ["smrac"]', "unknown mode 'smrac'"),
    ('modes = ["mrac"]\nscenario = ["paper", "nope"]', "unknown scenario 'nope'"),
    ('seeds = 2', "'modes' is missing"),
    ('modes = ["mrac"]\nseeds = 0', "seeds = 0 must be at least 1"),
    ('modes = ["mrac"]\nGamma = []', "'Gamma' is an empty list"),
    ('modes = ["mrac"]\nGamma = 1\n[controller]\nGamma = 2', "both as a grid key and in [controller]"),
    ('modes = ["mrac"]\n[controller]\nfeaturez = 3', "unknown controller parameter(s): featurez"),
    ('modes = ["mrac"]\nGamma = "fast"', "Gamma = 'fast' must be a number"),
    ('modes = ["mrac"', "not valid TOML"),
])
def test_invalid_sweep_files_give_one_line_errors(tmp_path, sdmrac, capsys, text, fragment):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(SweepFileError) as info:
        load_sweep(path)
    assert fragment in str(info.value) and "\n" not in str(info.value)
    assert sdmrac("sweep", path, "--workers", "0") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and fragment in err[0] and str(path) in err[0]


def test_missing_sweep_file_is_a_usage_error(tmp_path, sdmrac, capsys):
    assert sdmrac("sweep", tmp_path / "none.toml") == 2
    assert "sweep file not found" in capsys.readouterr().err


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_a_failing_point_is_reported_and_the_others_are_kept(fmus, tmp_path, sdmrac, capsys):
    sweep = tmp_path / "gamma.toml"
    sweep.write_text('modes = ["mrac"]\nseeds = 2\nGamma = [-1.0, 10.0]\nW_scale = [1.0, 2.0]\n'
                     'stop_time = 5.0\n')
    out = tmp_path / "out"
    code = sdmrac("sweep", sweep, "--out", out, "--workers", "0", "--build-dir", fmus["plant"].parent)
    stdout = capsys.readouterr().out
    assert code == 1 and "2 run(s) failed" in stdout
    runs = _rows(out / "runs.csv")
    assert len(runs) == 4
    failed = [r for r in runs if r["status"] == "failed"]
    assert [float(r["Gamma"]) for r in failed] == [-1.0, -1.0]
    assert all("Gamma = -1" in r["error"] and "out of range" in r["error"] and r["rms_e_phi"] == ""
               for r in failed)
    good = [r for r in runs if r["status"] == "ok"]
    assert [float(r["W_scale"]) for r in good] == [1.0, 2.0]
    assert all(r["error"] == "" for r in good)
    assert 0 < float(good[0]["rms_e_phi"]) < float(good[1]["rms_e_phi"])  # twice the uncertainty hurts
    summary = _rows(out / "summary.csv")
    assert [(r["Gamma"], r["W_scale"], r["n_ok"], r["n_failed"]) for r in summary] == [
        ("-1.0", "1.0", "0", "1"), ("-1.0", "2.0", "0", "1"), ("10.0", "1.0", "1", "0"),
        ("10.0", "2.0", "1", "0")]
    assert summary[2]["rms_e_phi_mean"] == good[0]["rms_e_phi"]
    assert "out of range" in (out / "summary.md").read_text()

    # W_scale really scales the plant: at t = 0 (same state) Delta doubles.
    store, plan = RunStore(out), load_sweep(sweep)
    ok = [s for s in plan.specs if dict(s.controller)["Gamma"] == 10.0]
    d1, d2 = (store.load(s).data for s in ok)
    x0 = np.radians(1.0)
    expected = sum(w * f for w, f in zip(PAPER_WEIGHTS, (1, x0, x0, x0 * x0, x0 * x0, x0 ** 3)))
    assert d1["plant.Delta"][0] == pytest.approx(expected, rel=1e-12)
    assert d2["plant.Delta"][0] == pytest.approx(2 * expected, rel=1e-12)


def test_the_documented_example_sweep_file_is_valid():
    plan = load_sweep(Path(__file__).resolve().parent.parent / "docs" / "sweep-example.toml")
    assert len(plan.specs) == 2 * 3 * (1 + 3)
    assert {dict(s.plant)["max_step"] for s in plan.specs} == {0.005}


def test_the_non_wing_rock_sweep_file_is_the_compare_condition_at_gamma_100():
    from cosim.experiments.conditions import get_condition

    plan = load_sweep(Path(__file__).resolve().parent.parent / "docs" / "sweep-non-wing-rock.toml")
    assert sorted((s.mode, s.seed) for s in plan.specs) == [
        (m, k) for m in ("dmrac", "sdmrac") for k in range(5)]
    assert {dict(s.controller)["Gamma"] for s in plan.specs} == {100.0}
    assert {s.plant for s in plan.specs} == {tuple(sorted(get_condition("non_wing_rock").plant))}


def test_a_diverging_point_is_a_result_not_a_failure(fmus, tmp_path, sdmrac, capsys):
    sweep = tmp_path / "scale.toml"
    sweep.write_text('modes = ["baseline"]\nW_scale = [1.0, 2.0]\nstop_time = 30.0\n')
    out = tmp_path / "out"
    args = ("sweep", sweep, "--out", out, "--workers", "0", "--build-dir", fmus["plant"].parent)
    code = sdmrac(*args)
    stdout = capsys.readouterr().out
    assert code == 0 and "2 run(s): 1 ok, 1 diverged, 0 failed" in stdout
    ok, diverged = _rows(out / "runs.csv")
    assert (ok["status"], ok["diverged_at_s"]) == ("ok", "") and float(ok["rms_e_phi"]) > 0
    assert diverged["status"] == "diverged" and diverged["error"] == "" and diverged["rms_e_phi"] == ""
    assert [(r["n_ok"], r["n_diverged"], r["n_failed"]) for r in _rows(out / "summary.csv")] == [
        ("1", "0", "0"), ("0", "1", "0")]
    assert "diverged at t = " in (out / "summary.md").read_text()

    # The same point through the master: the plant FMU refuses the step from the last recorded row.
    spec = load_sweep(sweep).specs[1]
    sim = closed_loop(fmus, get_scenario("paper"), spec.controller_values(), spec.plant_values())
    with pytest.raises(SimulationError) as err:
        sim.run(30.0, 0.01)
    t_refused = float(re.search(r"failed at t = (\S+) s", str(err.value)).group(1))
    record = RunStore(out).load(spec)
    assert record.data["time"][-1] == pytest.approx(t_refused, abs=1e-12)
    assert float(diverged["diverged_at_s"]) == pytest.approx(t_refused + 0.01, abs=1e-12)
    phi = float(re.search(r"state phi = (\S+) rad", record.info["divergence"]["message"]).group(1))
    assert abs(phi) > 10 and record.info["divergence"]["bound"] == "|phi| <= 10 rad, |p| <= 100 rad/s"

    # A diverged run is done: the same command runs nothing again.
    assert sdmrac(*args) == 0 and "0 run(s) executed, 2 already done" in capsys.readouterr().out
