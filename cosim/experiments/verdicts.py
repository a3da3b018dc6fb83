"""Does the data support the paper's claims?  One verdict per claim, with its numbers.

The claims of the paper's evaluation section, for a *candidate* (S-DMRAC)
against a *reference* (DMRAC), each on per-run metrics of
:mod:`cosim.experiments.metrics` over the seeds of both modes:

1. less oscillation in state tracking: lower total variation of the tracking
   errors, ``TV(e_phi)`` [rad] **and** ``TV(e_p)`` [rad/s];
2. a less noisy uncertainty estimate: lower ``RMS(u_{k+1} - u_k)``
   [rad/s^2 per step], judged separately for (2a) the applied estimate
   ``u_ad`` (in S-DMRAC one draw of the features, as the paper's control law
   uses it) and (2b) the mean estimate ``u_ad_mean`` over the draws (the
   centre of the paper's confidence band); both are reported;
3. the weights converge (evolve steadily): lower
   ``sum_k ||W_{k+1} - W_k||_1`` over the second half of the run;
4. the confidence band narrows where the command varies (candidate only):
   per seed, the mean ``u_ad_std`` in the windows after command changes is
   lower than in the quiet windows.

Rule: claims 1-3 use a one-sided Welch t-test (unequal variances) of
"candidate mean < reference mean" over seeds; claim 4 a one-sided paired
t-test of "active < quiet" over the candidate's seeds.  A claim *holds* if
every test it needs has ``p < ALPHA``.  Otherwise it *does not hold* if the
opposite direction of one of its tests is significant, or if every group has
at least :data:`MIN_SEEDS` runs; with fewer runs it is *undecided*: too few
seeds for the test to have the power to find the effect (a significant result
with few seeds still counts: the level of the test does not depend on ``n``).
It is *not evaluable* with fewer than two successful runs per group, NaN
metrics (no command change in the horizon) or no spread at all (the t
statistic is undefined).

:data:`MIN_SEEDS` is the smallest number of seeds per mode at which the
one-sided Welch test at level :data:`ALPHA` has power :data:`POWER` for the
smallest effect the claims' tests show in the committed 5-seed experiment
(``docs/paper``): TV(e_phi) of claim 1, standardised difference
``d = (mean_b - mean_a) / sqrt((s_a^2 + s_b^2) / 2) = 3.6`` with DMRAC's
spread 4x S-DMRAC's (:data:`EFFECT_SEEN`, :data:`SD_RATIO_SEEN`).  With such
unequal spreads the Welch test has about ``n - 1`` degrees of freedom, so
with 2 seeds (one-sided critical t = 6.3 at 1 degree of freedom) it finds
that effect only about half the time, and a "does not hold" from 2 seeds says
nothing.  See :func:`welch_power`.
"""
from __future__ import annotations

import math
import warnings
from functools import partial
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
from scipy import stats

from .aggregate import format_number, value_of
from .metrics import ACTIVE_WINDOW_S

#: Significance level of every test.
ALPHA = 0.05

HOLDS, FAILS, UNDECIDED, UNDETERMINED = "holds", "does not hold", "undecided", "not evaluable"

#: Power asked of a test before a non-significant result counts as "does not hold".
POWER = 0.8
#: Smallest standardised effect among the claims' tests in the committed 5-seed run (claim 1,
#: TV(e_phi): 2.67 +- 0.04 vs 3.07 +- 0.15 rad), and the ratio of the two modes' spreads there.
EFFECT_SEEN, SD_RATIO_SEEN = 3.6, 4.0


def welch_power(n: int, d: float, sd_ratio: float, alpha: float = ALPHA) -> float:
    """Power of the one-sided Welch t-test at level ``alpha`` with ``n`` runs per group.

    For normal samples with spreads ``1`` and ``sd_ratio`` whose means differ
    by ``d * sqrt((1 + sd_ratio^2) / 2)``: ``P(T > t_{1-alpha, nu})`` with ``T``
    non-central t of ``nu`` degrees of freedom and non-centrality
    ``delta / sqrt((1 + sd_ratio^2) / n)``; ``nu`` is the Welch-Satterthwaite
    value for the true spreads, ``(n - 1) (1 + r^2)^2 / (1 + r^4)``, ``r = sd_ratio``.
    The test's own ``nu`` varies with the sample spreads; a simulation of
    ``scipy.stats.ttest_ind`` agrees to 0.03 (tests/test_experiments_metrics.py).
    """
    v1, v2 = 1.0, sd_ratio ** 2
    nu = (n - 1) * (v1 + v2) ** 2 / (v1 ** 2 + v2 ** 2)
    noncentrality = d * math.sqrt((v1 + v2) / 2) / math.sqrt((v1 + v2) / n)
    return float(stats.nct.sf(stats.t.isf(alpha, nu), nu, noncentrality))


def seeds_needed(d: float, sd_ratio: float, power: float = POWER, alpha: float = ALPHA) -> int:
    """Smallest ``n >= 2`` with :func:`welch_power` ``>= power``."""
    n = 2
    while welch_power(n, d, sd_ratio, alpha) < power:
        n += 1
    return n


#: Seeds per mode below which a claim that is not significant is "undecided" (module docstring).
MIN_SEEDS = seeds_needed(EFFECT_SEEN, SD_RATIO_SEEN)


@dataclass
class Test:
    """One one-sided t-test of ``mean(a) < mean(b)``."""

    measure: str
    a: list[float]
    b: list[float]
    kind: str  # "welch" or "paired"
    t: float = math.nan
    p_less: float = math.nan
    p_greater: float = math.nan
    problem: str | None = None

    def __post_init__(self) -> None:
        a, b = np.array(self.a), np.array(self.b)
        if len(a) < 2 or len(b) < 2:
            self.problem = f"{self.measure}: needs at least 2 successful runs per group " \
                           f"(have {len(a)} and {len(b)})"
        elif np.isnan(a).any() or np.isnan(b).any():
            self.problem = f"{self.measure}: undefined in some runs (no command change in the horizon?)"
        else:
            test = stats.ttest_rel if self.kind == "paired" else partial(stats.ttest_ind, equal_var=False)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # zero spread: nan, reported below
                less = test(a, b, alternative="less")
                greater = test(a, b, alternative="greater")
            self.t, self.p_less = float(less.statistic), float(less.pvalue)
            self.p_greater = float(greater.pvalue)
            if math.isnan(self.p_less):
                self.problem = f"{self.measure}: no spread over the runs, the t statistic is undefined"

    @property
    def significant(self) -> bool:
        return self.problem is None and self.p_less < ALPHA

    def describe(self, a_label: str, b_label: str) -> str:
        if self.problem:
            return self.problem
        text = (f"{self.measure}: {a_label} {_mean_std(self.a)} vs {b_label} {_mean_std(self.b)} "
                f"(n = {len(self.a)}, {len(self.b)}); t = {self.t:.3g}, one-sided p = {self.p_less:.3g}")
        if self.p_greater < ALPHA:
            text += f"; the opposite ({a_label} higher) is significant, p = {self.p_greater:.3g}"
        return text


def _mean_std(x: Sequence[float]) -> str:
    return f"{format_number(float(np.mean(x)))} ± {format_number(float(np.std(x, ddof=1)))}"


@dataclass
class Verdict:
    claim: str
    statement: str
    measure: str
    rule: str
    status: str
    details: list[str] = field(default_factory=list)
    tests: list[Test] = field(default_factory=list)
    #: Why the status is what it is when that is not the tests alone (e.g. too few seeds).
    note: str = ""

    @property
    def status_text(self) -> str:
        """``status`` with its note, e.g. ``"undecided (n = 2 seeds; at least 3 needed)"``."""
        return f"{self.status} ({self.note})" if self.note else self.status

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["tests"] = [{k: (None if isinstance(v, float) and math.isnan(v) else v)
                       for k, v in asdict(t).items()} for t in self.tests]
        return d


def _verdict(claim: str, statement: str, measure: str, rule: str, tests: list[Test],
             a_label: str, b_label: str) -> Verdict:
    note = ""
    if any(t.problem for t in tests):
        status = UNDETERMINED
    elif all(t.significant for t in tests):
        status = HOLDS
    else:
        status = FAILS
        n = min(min(len(t.a), len(t.b)) for t in tests)
        if n < MIN_SEEDS and not any(t.p_greater < ALPHA for t in tests):
            status = UNDECIDED
            note = f"n = {n} seeds; at least {MIN_SEEDS} needed for {POWER:.0%} power"
    return Verdict(claim, statement, measure, rule, status,
                   [t.describe(a_label, b_label) for t in tests], tests, note)


def _values(entries: Sequence[Mapping[str, Any]], name: str) -> list[float]:
    return [value_of(e, name) for e in entries if e["status"] == "ok"]


def paper_verdicts(candidate: Sequence[Mapping[str, Any]], reference: Sequence[Mapping[str, Any]],
                   cand_label: str, ref_label: str) -> list[Verdict]:
    """The four verdicts from the stored entries of the candidate's and the reference's runs."""
    welch = (f"one-sided Welch t-test over seeds (scipy.stats.ttest_ind, equal_var=False, "
             f"alternative='less'), holds if p < {ALPHA:g}")

    def lower(name: str) -> Test:
        return Test(name, _values(candidate, name), _values(reference, name), "welch")

    out = [
        _verdict("1", f"{cand_label} has less oscillation in state tracking than {ref_label}",
                 "oscillation = total variation of the tracking errors over the run, "
                 "tv_e_phi = sum_k |e_phi(k+1) - e_phi(k)| [rad] and tv_e_p [rad/s]; "
                 "both must be lower",
                 welch + " for both measures", [lower("tv_e_phi"), lower("tv_e_p")],
                 cand_label, ref_label),
        _verdict("2a", f"{cand_label}'s applied uncertainty estimate u_ad is less noisy than "
                 f"{ref_label}'s",
                 "noise_u_ad = RMS of the first difference u_ad(k+1) - u_ad(k) over the run "
                 "[rad/s^2 per step]; u_ad is the estimate the control law applies (one draw "
                 "of the features per step in S-DMRAC)", welch, [lower("noise_u_ad")],
                 cand_label, ref_label),
        _verdict("2b", f"{cand_label}'s mean uncertainty estimate u_ad_mean is less noisy than "
                 f"{ref_label}'s",
                 "noise_u_ad_mean = RMS of the first difference of u_ad_mean = W^T mean_i "
                 "Phi_i(x) over the run [rad/s^2 per step], the centre of the confidence band "
                 "(= u_ad for DMRAC)", welch, [lower("noise_u_ad_mean")], cand_label, ref_label),
        _verdict("3", f"{cand_label}'s outer-layer weights W converge (evolve steadily) compared "
                 f"to {ref_label}",
                 "tv_W_2nd_half = sum over the steps of the second half of ||W(k+1) - W(k)||_1 "
                 "[units of W]", welch, [lower("tv_W_2nd_half")], cand_label, ref_label),
    ]
    band = Test("mean u_ad_std, active vs quiet windows", _values(candidate, "band_active"),
                _values(candidate, "band_quiet"), "paired")  # pairs: the same successful runs
    out.append(_verdict(
        "4", f"{cand_label}'s confidence band narrows where the command varies",
        f"per seed: band_active = mean u_ad_std over [t_c, t_c + {ACTIVE_WINDOW_S:g} s) after each "
        "change t_c of the command r, band_quiet = mean u_ad_std over the rest of the run after "
        "the first change [rad/s^2]",
        f"one-sided paired t-test over the {cand_label} seeds (scipy.stats.ttest_rel, "
        f"alternative='less'), holds if p < {ALPHA:g}", [band], "active", "quiet"))
    return out


def verdicts_markdown(verdicts: Sequence[Verdict]) -> str:
    """The verdicts as a markdown document."""
    lines = ["# Verdicts on the paper's claims", ""]
    for v in verdicts:
        lines += [f"## Claim {v.claim}: {v.statement} — **{v.status_text}**", "",
                  f"- measure: {v.measure}", f"- rule: {v.rule}"]
        lines += [f"- {d}" for d in v.details]
        lines.append("")
    return "\n".join(lines)
