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
every test it needs has ``p < ALPHA``; otherwise it *does not hold* (and the
text says if the opposite direction is significant).  It is *not evaluable*
with fewer than two successful runs per group, NaN metrics (no command
change in the horizon) or no spread at all (the t statistic is undefined).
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

HOLDS, FAILS, UNDETERMINED = "holds", "does not hold", "not evaluable"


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

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["tests"] = [{k: (None if isinstance(v, float) and math.isnan(v) else v)
                       for k, v in asdict(t).items()} for t in self.tests]
        return d


def _verdict(claim: str, statement: str, measure: str, rule: str, tests: list[Test],
             a_label: str, b_label: str) -> Verdict:
    if any(t.problem for t in tests):
        status = UNDETERMINED
    else:
        status = HOLDS if all(t.significant for t in tests) else FAILS
    return Verdict(claim, statement, measure, rule, status,
                   [t.describe(a_label, b_label) for t in tests], tests)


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
        lines += [f"## Claim {v.claim}: {v.statement} — **{v.status}**", "",
                  f"- measure: {v.measure}", f"- rule: {v.rule}"]
        lines += [f"- {d}" for d in v.details]
        lines.append("")
    return "\n".join(lines)
