"""Per-run metrics and the verdicts' statistics against hand-computed values."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from cosim.experiments.aggregate import mean_pm_std, summarize
from cosim.experiments.metrics import METRIC_NAMES, command_windows, run_metrics
from cosim.experiments.verdicts import (ALPHA, EFFECT_SEEN, FAILS, HOLDS, MIN_SEEDS, POWER, SD_RATIO_SEEN,
                                       UNDECIDED, UNDETERMINED, paper_verdicts, verdicts_markdown,
                                       welch_power)


def recorded(**columns) -> np.ndarray:
    data = np.zeros(len(columns["time"]), dtype=[(name, "f8") for name in columns])
    for name, values in columns.items():
        data[name] = values
    return data


#: Six rows 3 s apart; the second half is t >= 7.5 s (rows 3..5); r changes at t = 6 s,
#: so with the 5 s window rows t = 6, 9 are active and t = 12, 15 quiet.
HAND = recorded(**{
    "time": [0, 3, 6, 9, 12, 15],
    "plant.phi": [0, 1, 0, -1, 0, 0], "controller.phi_m": [0, 0, 0, 0, 0, 0],
    "plant.p": [1, 1, 1, 1, 1, 1], "controller.p_m": [0, 0, 2, 2, 1, 1],
    "controller.u_ad": [0, 0, 0, 1, 2, 2], "plant.Delta": [0, 0, 0, 0, 0, 4],
    "controller.u_ad_mean": [0, 1, 0, 1, 1, 1],
    "controller.u_ad_std": [9, 9, 2, 4, 1, 3],
    "controller.delta_a": [3, -3, 3, -3, 0, 0],
    "controller.n_weights": [2] * 6,
    "controller.W_1": [5, 5, 5, 1, 2, 4], "controller.W_2": [0, 0, 0, 0, -1, -1],
    "controller.W_3": [0, 0, 0, 0, 0, 100],  # beyond n_weights: must be ignored
    "controller.train_count": [0, 0, 1, 1, 2, 2],
    "command.r": [0, 0, 1, 1, 1, 1],
})


def _step_response(tau: float, omega_n: float = 2.0, zeta: float = 0.5) -> float:
    """phi of the reference model from rest after a unit step of r, ``tau`` seconds later."""
    wd = omega_n * math.sqrt(1 - zeta ** 2)
    return 1 - math.exp(-zeta * omega_n * tau) * (math.cos(wd * tau)
                                                  + zeta / math.sqrt(1 - zeta ** 2) * math.sin(wd * tau))


def test_every_metric_equals_its_hand_computed_value():
    m = run_metrics(HAND)
    # the unhedged reference starts at x_m(0) = 0 and sees r = 1 from t = 6 s on
    e_ref = [0, 1, 0, -1 - _step_response(3), -_step_response(6), -_step_response(9)]
    expected = {
        "rms_e_phi": math.sqrt(2 / 6), "max_e_phi": 1.0,
        "rms_e_phi_ref": math.sqrt(sum(e * e for e in e_ref) / 6),
        "max_e_phi_ref": max(abs(e) for e in e_ref),
        "rms_e_p": math.sqrt(4 / 6), "max_e_p": 1.0,
        "tv_e_phi": 4.0, "tv_e_p": 3.0,
        "rms_uad_error_2nd_half": math.sqrt((1 + 4 + 4) / 3),
        "noise_u_ad": math.sqrt(2 / 5),
        "rms_uad_mean_error_2nd_half": math.sqrt((1 + 1 + 9) / 3),
        "noise_u_ad_mean": math.sqrt(3 / 5),
        "tv_W_2nd_half": 4.0,
        "rms_delta_a": math.sqrt(6.0),
        "chatter": math.sqrt((36 + 36 + 9 + 0) / 4),  # not the step 3 -> 6 s, where r changes
        "trainings": 2.0,
        "band_active": 3.0, "band_quiet": 2.0,
    }
    assert set(m) == set(METRIC_NAMES) == set(expected)
    for name, value in expected.items():
        assert m[name] == pytest.approx(value, rel=1e-12), name


def test_command_windows_follow_every_change_and_are_empty_without_one():
    t = np.arange(0.0, 10.0, 1.0)
    r = np.where((t >= 2) & (t < 6), 1.0, 0.0)  # changes at t = 2 and t = 6
    active, quiet = command_windows(t, r, window=1.5)
    assert t[active].tolist() == [2, 3, 6, 7]
    assert t[quiet].tolist() == [4, 5, 8, 9]
    active, quiet = command_windows(t, np.zeros_like(t))
    assert not active.any() and not quiet.any()
    assert math.isnan(run_metrics(recorded(**{**{n: HAND[n] for n in HAND.dtype.names},
                                              "command.r": np.zeros(6)}))["band_quiet"])


def _entry(**metrics):
    return {"status": "ok", "metrics": metrics, "wall_time_s": metrics.pop("wall", 1.0)}


def test_summary_is_mean_and_sample_std_of_the_successful_runs_only():
    entries = [_entry(tv_e_phi=1.0, wall=2.0), _entry(tv_e_phi=3.0, wall=4.0),
               {"status": "failed", "metrics": {}, "error": "x"},
               {"status": "diverged", "metrics": {}, "error": None}]
    s = summarize(entries)
    assert (s.n_ok, s.n_diverged, s.n_failed) == (2, 1, 1)
    assert s.mean["tv_e_phi"] == 2.0 and s.std["tv_e_phi"] == pytest.approx(math.sqrt(2.0))
    assert s.mean["wall_time_s"] == 3.0
    assert math.isnan(summarize(entries[:1]).std["tv_e_phi"])
    assert mean_pm_std(2.0, math.sqrt(2.0)) == "2 ± 1.414" and mean_pm_std(2.0, math.nan) == "2"


def _welch_p_less(a, b):
    """One-sided Welch p-value from the textbook formulas (independent of ttest_ind)."""
    a, b = np.asarray(a), np.asarray(b)
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    t = (a.mean() - b.mean()) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))
    return t, stats.t.cdf(t, df)


def test_verdicts_apply_one_sided_welch_and_paired_tests():
    cand = [_entry(tv_e_phi=x, tv_e_p=y, noise_u_ad=n, noise_u_ad_mean=n, tv_W_2nd_half=w, band_active=ba, band_quiet=bq)
            for x, y, n, w, ba, bq in [(1.0, 2.0, 0.5, 9.0, 0.1, 0.3), (1.2, 2.1, 0.6, 9.5, 0.2, 0.5),
                                       (1.1, 1.9, 0.4, 8.0, 0.15, 0.35)]]
    ref = [_entry(tv_e_phi=x, tv_e_p=y, noise_u_ad=n, noise_u_ad_mean=n, tv_W_2nd_half=w)
           for x, y, n, w in [(2.0, 2.05, 0.1, 9.0), (2.2, 1.95, 0.2, 9.6), (2.4, 2.0, 0.15, 8.1)]]
    v1, v2, v2b, v3, v4 = paper_verdicts(cand, ref, "S", "D")
    t, p = _welch_p_less([1.0, 1.2, 1.1], [2.0, 2.2, 2.4])
    assert v1.tests[0].t == pytest.approx(t) and v1.tests[0].p_less == pytest.approx(p)
    assert p < 0.05 and v1.tests[0].significant
    assert v1.status == FAILS  # tv_e_p is not lower: both measures are needed
    assert v2.status == FAILS and "the opposite (S higher) is significant" in v2.details[0]
    assert v2b.status == v2.status and v2b.tests[0].measure == "noise_u_ad_mean"
    assert v3.status == FAILS and not v3.tests[0].p_greater < 0.05  # equal means: no difference
    diff = np.array([0.1, 0.2, 0.15]) - np.array([0.3, 0.5, 0.35])
    t4 = diff.mean() / (diff.std(ddof=1) / math.sqrt(3))
    assert v4.status == HOLDS and v4.tests[0].t == pytest.approx(t4)
    assert v4.tests[0].p_less == pytest.approx(stats.t.cdf(t4, 2))


def test_verdicts_are_not_evaluable_with_one_run_or_undefined_bands():
    cand = [_entry(tv_e_phi=1.0, tv_e_p=1.0, noise_u_ad=1.0, noise_u_ad_mean=1.0, tv_W_2nd_half=1.0,
                   band_active=float("nan"), band_quiet=float("nan"))] * 2
    ref = [_entry(tv_e_phi=2.0, tv_e_p=2.0, noise_u_ad=2.0, noise_u_ad_mean=2.0, tv_W_2nd_half=2.0)]
    verdicts = paper_verdicts(cand, ref, "S", "D")
    assert [v.status for v in verdicts] == [UNDETERMINED] * 5
    assert "at least 2 successful runs" in verdicts[0].details[0]
    assert "undefined in some runs" in verdicts[4].details[0]


def test_min_seeds_is_the_smallest_n_with_the_stated_power_of_the_welch_test():
    # Monte Carlo of scipy's own Welch test on normal samples with the effect seen (d = 3.6, spreads 1:4).
    rng = np.random.default_rng(1)
    shift = EFFECT_SEEN * math.sqrt((1 + SD_RATIO_SEEN ** 2) / 2)

    def simulated_power(n, reps=20_000):
        a = rng.normal(0.0, 1.0, (reps, n))
        b = rng.normal(shift, SD_RATIO_SEEN, (reps, n))
        return float(np.mean(stats.ttest_ind(a, b, axis=1, equal_var=False, alternative="less").pvalue < ALPHA))

    powers = {n: simulated_power(n) for n in (2, 3, 5)}
    for n, p in powers.items():
        assert welch_power(n, EFFECT_SEEN, SD_RATIO_SEEN) == pytest.approx(p, abs=0.03)
    assert MIN_SEEDS == 3
    assert powers[MIN_SEEDS - 1] < POWER - 0.2 and powers[MIN_SEEDS] > POWER + 0.05


def _claim1(cand, ref):
    return paper_verdicts([_entry(tv_e_phi=x, tv_e_p=x, noise_u_ad=1.0, noise_u_ad_mean=1.0,
                                  tv_W_2nd_half=1.0, band_active=0.1, band_quiet=0.2) for x in cand],
                          [_entry(tv_e_phi=x, tv_e_p=x, noise_u_ad=1.0, noise_u_ad_mean=1.0,
                                  tv_W_2nd_half=1.0) for x in ref], "S", "D")[0]


def test_two_seeds_leave_a_claim_undecided_unless_a_test_is_significant():
    # Seeds 0 and 1 of the paper's TV(e_phi): one-sided p = 0.063, as `sdmrac paper --seeds 2` found.
    v = _claim1([2.6707, 2.6321], [3.3142, 3.0798])
    assert v.tests[0].p_less == pytest.approx(0.063, abs=0.001)
    assert v.status == UNDECIDED and v.status_text == "undecided (n = 2 seeds; at least 3 needed for 80% power)"
    assert "undecided (n = 2 seeds" in verdicts_markdown([v])
    assert _claim1([2.6707, 2.6721], [3.3142, 3.3198]).status == HOLDS  # significant already with 2
    assert _claim1([3.3142, 3.3198], [2.6707, 2.6721]).status == FAILS  # the opposite is significant
    assert _claim1([2.6707, 2.6321, 2.70], [3.3142, 3.0798, 2.6]).status == FAILS  # enough seeds
