"""`sdmrac compare`: the tuning rule, the conditions catalogue, the true-state metrics, a smoke run."""
from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

import cosim.cli
from cosim.experiments.compare import CONTENDERS, CompareDesign
from cosim.experiments.conditions import (CHOWDHARY_WEIGHTS, CONDITIONS, ELZEBDA_WEIGHTS, NOISE,
                                          get_condition)
from cosim.experiments.metrics import run_metrics
from cosim.experiments.spec import SpecError
from cosim.experiments.tuning import GridScore, select
from fmu_plant import wing_rock
from tests.fmi_driver import Driven


# ---------------------------------------------------------------------- the selection rule
def score(gamma, rms, chatter, n_ok=2, n_runs=2):
    return GridScore((("Gamma", gamma),), rms, chatter, n_ok, n_runs)


def test_select_takes_the_smallest_error_among_the_points_under_the_bound():
    scores = [score(1, 0.10, 0.05), score(10, 0.03, 0.08), score(100, 0.01, 0.20)]
    chosen = select(scores, 0.09)
    assert chosen.point == (("Gamma", 10),) and chosen.meets_bound
    assert select(scores, 0.5).point == (("Gamma", 100),)  # a looser bound admits Gamma = 100
    assert select(scores, 0.08).point == (("Gamma", 10),)  # the bound is inclusive


def test_select_breaks_an_exact_tie_by_grid_order():
    assert select([score(3, 0.02, 0.01), score(30, 0.02, 0.01)], 1.0).point == (("Gamma", 3),)
    assert select([score(30, 0.02, 0.01), score(3, 0.02, 0.01)], 1.0).point == (("Gamma", 30),)


def test_select_skips_points_with_a_diverged_run_or_a_nan_metric():
    scores = [score(100, 0.001, 0.01, n_ok=1), score(30, float("nan"), 0.01), score(1, 0.5, 0.01)]
    assert select(scores, 1.0).point == (("Gamma", 1),)


def test_nothing_under_the_bound_takes_the_least_chatter_and_says_so():
    chosen = select([score(1, 0.1, 0.3), score(10, 0.01, 0.2), score(100, 0.001, 0.5)], 0.09)
    assert chosen.point == (("Gamma", 10),) and not chosen.meets_bound
    assert "bound not met" in chosen.reason and "0.09" in chosen.reason


def test_nothing_complete_selects_nothing():
    chosen = select([score(1, math.nan, math.nan, n_ok=0), score(10, 0.1, 0.1, n_ok=1)], 1.0)
    assert chosen.point is None and not chosen.meets_bound
    assert "no grid point completed" in chosen.reason
    assert select([], 1.0).point is None


# ---------------------------------------------------------------------- conditions
def test_every_condition_sets_what_it_says():
    assert CONDITIONS["paper"].plant == () and CONDITIONS["paper"].scenario == "paper"
    assert CONDITIONS["steps"].scenario == "steps" and CONDITIONS["steps"].plant == ()
    assert get_condition("noise").plant_values(7) == {**NOISE, "seed": 7}
    assert NOISE == {"sensor_noise_phi": 0.01, "sensor_noise_p": 0.05}
    limits = {"delta_a_limit": 3.0, "delta_a_rate_limit": 20.0}
    for variant in ("model", "measured", "off"):
        assert get_condition(f"saturation_{variant}").plant_values(7) == limits
    assert dict(get_condition("saturation_model").controller) == {"hedging": "model", **limits}
    assert dict(get_condition("saturation_measured").controller) == {"hedging": "measured"}
    assert dict(get_condition("saturation_off").controller) == {"hedging": "off"}
    assert get_condition("saturation_tight_off").plant_values(0) == {**limits, "delta_a_limit": 2.75}
    assert get_condition("rate_limit_model").plant_values(0) == {"delta_a_rate_limit": 10.0}
    assert dict(get_condition("delay_model").controller) == {"hedging": "model", "delta_a_delay": 0.05}
    assert CONDITIONS["paper"].controller == ()
    W = lambda ws: {f"W{i}": w for i, w in enumerate(ws)}  # noqa: E731
    assert get_condition("chowdhary").plant_values(0) == W((0.8, 0.2314, 0.6918, -0.6245, 0.0095, 0.0214))
    assert CHOWDHARY_WEIGHTS == (0.8, 0.2314, 0.6918, -0.6245, 0.0095, 0.0214)
    assert get_condition("elzebda").plant_values(0) == W(ELZEBDA_WEIGHTS)
    assert ELZEBDA_WEIGHTS == (0.0, -18.59521, 15.162375, -62.45153, 9.54708, 21.45291)
    tenth = get_condition("elzebda_tenth").plant_values(0)
    assert tenth == pytest.approx(W(0.1 * w for w in ELZEBDA_WEIGHTS))
    assert get_condition("non_wing_rock").plant_values(3) == {**W((0.0,) * 6), "U_sin": 2.0, "U_bump": 3.0}
    assert [c.name for c in CONDITIONS.values() if c.noisy] == ["noise"]


@pytest.mark.parametrize("name", ["chowdhary", "elzebda", "non_wing_rock"])
def test_a_condition_reaches_the_plant_fmu(fmus, name):
    """The plant's Delta at a few states is the condition's closed-form uncertainty."""
    values = get_condition(name).plant_values(0)
    W = [values.get(f"W{i}", wing_rock.PAPER_WEIGHTS[i]) for i in range(6)]
    U_sin, U_bump = values.get("U_sin", 0.0), values.get("U_bump", 0.0)
    for phi, p in ((0.5, 0.0), (-0.3, 0.7)):
        plant = Driven(fmus["plant"], parameters={**values, "phi0": phi, "p0": p})
        [delta] = plant.get("Delta")
        plant.close()
        want = (W[0] + W[1] * phi + W[2] * p + W[3] * abs(phi) * p + W[4] * abs(p) * p + W[5] * phi ** 3
                + U_sin * math.sin(2 * phi) * math.cos(p)
                + U_bump * math.exp(-((phi - 0.5) ** 2 + p ** 2) / 0.18))
        assert delta == pytest.approx(want, rel=1e-12, abs=1e-12)


def test_an_unknown_condition_is_a_clear_error():
    with pytest.raises(SpecError, match=r"unknown condition 'nosie'; known: paper, steps, noise"):
        get_condition("nosie")
    with pytest.raises(SpecError, match="unknown condition 'nosie'"):
        CompareDesign(conditions=("paper", "nosie"))


def test_the_design_runs_deterministic_modes_once_without_noise_and_per_seed_with_it():
    design = CompareDesign(seeds=5, gammas=(10.0,), learning_grid=(("learning_rate", (0.001,)),))
    point = (("Gamma", 10.0),)
    assert len(design.runs("mrac", point, "paper", range(5))) == 1
    noisy = design.runs("rbf_mrac", point, "noise", range(5))
    assert [s.seed for s in noisy] == [0, 1, 2, 3, 4]
    assert [dict(s.plant)["seed"] for s in noisy] == [0, 1, 2, 3, 4]  # the noise follows the seed
    assert all(dict(s.controller)["basis"] == "rbf" for s in noisy)
    assert len(design.runs("sdmrac", point, "paper", range(5))) == 5
    tuning_seeds = {s.seed for s in design.tuning_specs()}
    assert tuning_seeds == {100, 101}
    assert len(design.grid("dmrac")) == 1 and len(design.grid("baseline")) == 1
    assert len(CompareDesign().grid("sdmrac")) == 5 * 2 * 2 and len(CompareDesign().grid("mrac")) == 5
    with pytest.raises(SpecError, match="must not overlap the tuning seeds"):
        CompareDesign(seeds=101)


# ---------------------------------------------------------------------- metrics on the true state
def recorded(**columns) -> np.ndarray:
    data = np.zeros(len(columns["time"]), dtype=[(name, "f8") for name in columns])
    for name, values in columns.items():
        data[name] = values
    return data


def test_tracking_errors_score_the_true_state_not_the_measurement():
    truth = [0.0, 0.1, 0.3, 0.2]
    noise = [0.05, -0.02, 0.04, -0.03]
    columns = {
        "time": [0.0, 0.01, 0.02, 0.03],
        "plant.phi_true": truth, "plant.phi": np.add(truth, noise),
        "plant.p_true": [1.0, 1.0, 0.0, 0.0], "plant.p": [1.5, 0.5, 0.2, 0.1],
        "controller.phi_m": [0.0, 0.0, 0.1, 0.1], "controller.p_m": [1.0, 0.0, 0.0, 0.0],
        "plant.Delta": [0.0] * 4, "controller.u_ad": [0.0] * 4, "controller.u_ad_mean": [0.0] * 4,
        "controller.u_ad_std": [0.0] * 4, "controller.delta_a": [0.0, 1.0, 3.0, 2.0],
        "controller.n_weights": [1] * 4, "controller.W_1": [0.0] * 4,
        "controller.train_count": [0] * 4, "command.r": [0.0] * 4,
    }
    m = run_metrics(recorded(**columns))
    # e_phi = phi_true - phi_m = [0, 0.1, 0.2, 0.1]; e_p = p_true - p_m = [0, 1, 0, 0]
    assert m["rms_e_phi"] == pytest.approx(math.sqrt((0.01 + 0.04 + 0.01) / 4), rel=1e-12)
    assert m["max_e_phi"] == pytest.approx(0.2, rel=1e-12)
    assert m["rms_e_p"] == pytest.approx(0.5, rel=1e-12)
    assert m["tv_e_phi"] == pytest.approx(0.1 + 0.1 + 0.1, rel=1e-12)
    assert m["chatter"] == pytest.approx(math.sqrt((1 + 4 + 1) / 3), rel=1e-12)
    # the measured phi would give a different score
    measured = np.add(truth, noise) - np.array(columns["controller.phi_m"])
    assert abs(math.sqrt(np.mean(measured ** 2)) - m["rms_e_phi"]) > 0.01


# ---------------------------------------------------------------------- the command
@pytest.fixture
def sdmrac():
    return lambda *args: cosim.cli.main([str(a) for a in args])


#: A subset of the conditions for the smoke run (every kind: scenario, noise, an actuator's variants).
SMOKE_CONDITIONS = ("paper", "steps", "noise", "saturation_model", "saturation_measured",
                    "saturation_off", "non_wing_rock")


@pytest.mark.slow
def test_compare_smoke_run_writes_every_table_for_every_condition_and_mode(fmus, tmp_path, sdmrac, capsys):
    out = tmp_path / "compare"
    build = fmus["plant"].parent
    args = ("compare", "--out", out, "--seeds", 2, "--stop-time", 2, "--gammas", "3,30",
            "--learning-rates", "0.001", "--train-steps", 30, "--workers", 0,
            "--conditions", ",".join(SMOKE_CONDITIONS), "--build-dir", build)
    assert sdmrac(*args) == 0
    stdout = capsys.readouterr().out
    assert "runs in the comparison, wall time" in stdout
    for name in ("tuning.md", "tuning.csv", "heldout.md", "heldout.csv", "claims.md", "claims.json",
                 "pareto.png", "actuators.md", "actuators.csv"):
        assert (out / name).stat().st_size > 0, name
    with open(out / "actuators.csv") as fh:
        actuators = list(csv.DictReader(fh))
    assert {(r["actuator"], r["hedging"], r["mode"]) for r in actuators} == {
        ("saturation", v, m) for v in ("model", "measured", "off") for m in CONTENDERS}
    with open(out / "tuning.csv") as fh:
        tuning = list(csv.DictReader(fh))
    adaptive = [name for name, c in CONTENDERS.items() if c.adaptive]
    assert len(tuning) == len(adaptive) * 2  # two Gammas, one learning point
    for mode in adaptive:
        rows = [r for r in tuning if r["mode"] == mode]
        assert sum(r["chosen"] == "1" for r in rows) == 1
        assert all(float(r["rms_e_phi_mean"]) > 0 for r in rows)
    with open(out / "heldout.csv") as fh:
        heldout = list(csv.DictReader(fh))
    assert {(r["condition"], r["mode"]) for r in heldout} == {(c, m) for c in SMOKE_CONDITIONS
                                                              for m in CONTENDERS}
    for r in heldout:  # every cell has numbers, or says all its runs diverged
        if int(r["n_ok"]):
            assert float(r["rms_e_phi_mean"]) >= 0 and float(r["chatter_mean"]) >= 0
        else:
            assert int(r["n_diverged"]) >= 1
    noisy = [r for r in heldout if r["condition"] == "noise"]
    assert all(int(r["n_ok"]) + int(r["n_diverged"]) == 2 for r in noisy)  # every seed, even for MRAC
    claims = json.loads((out / "claims.json").read_text())
    assert set(claims) == set(SMOKE_CONDITIONS)
    assert all([v["claim"] for v in vs] == ["1", "2a", "2b", "3", "4"] for vs in claims.values())
    text = (out / "claims.md").read_text()
    assert all(f"| {c} |" in text for c in SMOKE_CONDITIONS)
    # a second call resumes: nothing runs again
    assert sdmrac(*args) == 0
    assert "0 run(s) executed" in capsys.readouterr().out


@pytest.mark.parametrize("args,fragment", [
    (["--gammas", "1,x"], "argument --gammas: '1,x': expected a comma-separated list of positive numbers"),
    (["--gammas", "1,-3"], "must be positive"),
    (["--train-steps", "0"], "argument --train-steps"),
    (["--conditions", "paper,nosie"], "unknown condition 'nosie'"),
    (["--conditions", "steps"], "must include 'paper'"),
    (["--seeds", "200"], "must not overlap the tuning seeds"),
    (["--stop-time", "10.005"], "not a positive whole multiple"),
])
def test_compare_user_mistakes_give_one_line_and_exit_code_2(sdmrac, capsys, args, fragment):
    assert sdmrac("compare", *args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and fragment in err[0], err
