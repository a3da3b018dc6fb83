"""A fair, tuned comparison: every mode tuned by one protocol, then judged on held-out conditions.

Protocol (printed into every output):

1. **Modes**: ``baseline`` (no adaptation), ``mrac`` (oracle wing-rock
   basis), ``rbf_mrac`` (mode ``mrac`` with ``basis = rbf``), ``dmrac`` and
   ``sdmrac``; the deep modes and RBF-MRAC are never told the structure of the
   uncertainty.
2. **Tuning set**: the paper scenario and plant without noise
   (:data:`conditions.CONDITIONS` ``paper``), seeds :data:`TUNING_SEEDS`
   (distinct from the evaluation seeds ``0..N-1``).  Grid: ``Gamma`` in
   :data:`GAMMAS` for every adaptive mode and, for the deep modes, also
   ``learning_rate`` x ``train_steps`` in :data:`LEARNING_GRID` (the full
   product).  Per mode the point is chosen by :func:`.tuning.select`: the
   smallest mean RMS ``e_phi`` (true state) among the points whose every
   tuning run stayed bounded and whose mean chatter (RMS step change of
   ``delta_a`` without the command steps) is at most :data:`CHATTER_BOUND`.
3. **Held-out evaluation**: every mode with its tuned point on every
   condition of :mod:`.conditions`, evaluation seeds ``0..N-1`` (``N >= 5``
   by default); the deterministic modes (baseline, MRAC, RBF-MRAC) run once
   where there is no noise, and for every seed with noise (the plant's noise
   seed is the run's seed).
4. **Pareto**: RMS ``e_phi`` against chatter over the ``Gamma`` grid at each
   mode's tuned learning parameters, without noise (the tuning runs) and with
   the ``noise`` condition's sensor noise (own runs, the tuning seeds).
5. **Claims**: each of the paper's claims (:func:`.verdicts.paper_verdicts`,
   S-DMRAC against DMRAC, each with its tuned point) judged again in every
   condition.  Nothing is tuned to make a claim pass.

:data:`CHATTER_BOUND`, 0.04 rad/s^2 per step (an RMS command rate of 4
rad/s^3 at h = 0.01 s), is 3x the baseline's chatter on the tuning set, the
rate at which any controller must move to follow the reference model: it
admits every smooth adaptation and the Monte-Carlo noise S-DMRAC has by
design, and refuses a loop whose command shakes (measured: docs/compare.md,
"Protocol").

Outputs (besides the store's ``runs/`` and ``index.json``): ``tuning.md`` /
``tuning.csv``, ``heldout.md`` / ``heldout.csv``, ``actuators.md`` /
``actuators.csv`` (the actuator conditions side by side: hedging model,
measured, off), ``pareto.png``, ``claims.md`` / ``claims.json``.  Every number comes from the stored runs,
so an interrupted comparison resumes where it stopped.
"""
from __future__ import annotations

import itertools
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from matplotlib import ticker

from fmu_controller.modes import BASIS_TABLE, DEEP_MODES, DEFAULT_BASIS, MODE_TABLE, mode_info, mode_label

from ..build import written_by
from ..plots import plt, save_figure
from ..results import atomic_write_text
from .aggregate import csv_number, format_number, markdown_table, mean_pm_std, summarize, write_csv_rows
from .divergence import outcome_lines
from .conditions import ACTUATORS, CONDITIONS, HEDGING_VARIANTS, Condition, get_condition
from .execute import ExecutionReport, execute
from .protocol import CHATTER_BOUND, GAMMAS, LEARNING_GRID, SEEDS, TUNING_SEEDS
from .spec import RunSpec, SpecError, make_spec
from .store import RunStore
from .tuning import GridScore, Point, Selection, select
from .verdicts import Verdict, paper_verdicts



@dataclass(frozen=True)
class Contender:
    """One compared mode: a name, the controller mode and fixed controller overrides."""

    name: str
    label: str
    mode: str
    fixed: tuple[tuple[str, Any], ...] = ()

    @property
    def deterministic(self) -> bool:
        return not mode_info(self.mode).random

    @property
    def adaptive(self) -> bool:
        return mode_info(self.mode).adaptive


def _contenders() -> dict[str, Contender]:
    """Every mode of the mode table, and every fixed basis of the modes that use one
    (``mrac`` with the default basis, ``rbf_mrac``, ...), in the table's order."""
    out = []
    for mode in MODE_TABLE:
        bases = [b.name for b in BASIS_TABLE] if mode.uses_basis else [DEFAULT_BASIS]
        for basis in bases:
            default = basis == DEFAULT_BASIS
            out.append(Contender(mode.name if default else f"{basis}_{mode.name}",
                                 mode_label(mode.name, basis), mode.name,
                                 () if default else (("basis", basis),)))
    return {c.name: c for c in out}


CONTENDERS: dict[str, Contender] = _contenders()


@dataclass(frozen=True)
class CompareDesign:
    """Which runs the comparison makes (see the module docstring); ``stop_time = None``: each
    scenario's horizon [s]."""

    seeds: int = SEEDS
    stop_time: float | None = None
    gammas: tuple[float, ...] = GAMMAS
    learning_grid: tuple[tuple[str, tuple[Any, ...]], ...] = tuple(LEARNING_GRID.items())
    conditions: tuple[str, ...] = tuple(CONDITIONS)
    contenders: tuple[str, ...] = tuple(CONTENDERS)
    chatter_bound: float = CHATTER_BOUND
    tuning_seeds: tuple[int, ...] = TUNING_SEEDS
    step_size: float = 0.01

    def __post_init__(self) -> None:
        if not isinstance(self.seeds, int) or self.seeds < 1:
            raise SpecError(f"seeds = {self.seeds!r} must be a positive integer")
        if set(range(self.seeds)) & set(self.tuning_seeds):
            raise SpecError(f"evaluation seeds 0..{self.seeds - 1} must not overlap the tuning seeds "
                            f"{list(self.tuning_seeds)}")
        if not self.gammas or any(not (isinstance(g, (int, float)) and g > 0) for g in self.gammas):
            raise SpecError(f"Gamma grid {list(self.gammas)} must be positive numbers")
        for name, values in self.learning_grid:
            if not values:
                raise SpecError(f"learning grid {name}: no values")
        for name in self.conditions:
            get_condition(name)
        unknown = [c for c in self.contenders if c not in CONTENDERS]
        if unknown:
            raise SpecError(f"unknown mode(s) {', '.join(unknown)}; known: {', '.join(CONTENDERS)}")
        if "paper" not in self.conditions:
            raise SpecError("the conditions must include 'paper' (the tuning set)")
        self.tuning_specs()  # checks every name and value kind

    # -- grid and runs
    def grid(self, name: str) -> list[Point]:
        """The tuning grid of contender ``name``, smallest Gamma first."""
        c = CONTENDERS[name]
        if not c.adaptive:
            return [()]
        learning = self.learning_grid if c.mode in DEEP_MODES else ()
        names = ["Gamma", *(n for n, _ in learning)]
        return [tuple(zip(names, values)) for values in
                itertools.product([float(g) for g in self.gammas], *(v for _, v in learning))]

    def spec(self, name: str, point: Point, condition: Condition, seed: int) -> RunSpec:
        c = CONTENDERS[name]
        return make_spec(c.mode, seed, condition.scenario, self.step_size, self.stop_time,
                         controller={**dict(c.fixed), **dict(point), **dict(condition.controller)},
                         plant=condition.plant_values(seed))

    def seeds_for(self, name: str, condition: Condition, seeds: Sequence[int]) -> list[int]:
        """``seeds``, or only the first for a deterministic mode without noise."""
        return list(seeds[:1]) if CONTENDERS[name].deterministic and not condition.noisy else list(seeds)

    def runs(self, name: str, point: Point, condition: str, seeds: Sequence[int]) -> list[RunSpec]:
        cond = get_condition(condition)
        return [self.spec(name, point, cond, s) for s in self.seeds_for(name, cond, seeds)]

    def tuning_specs(self) -> list[RunSpec]:
        return [s for n in self.contenders for pt in self.grid(n)
                for s in self.runs(n, pt, "paper", self.tuning_seeds)]

    def evaluation_specs(self, chosen: Mapping[str, Point | None]) -> list[RunSpec]:
        return [s for n in self.contenders if chosen.get(n) is not None for cond in self.conditions
                for s in self.runs(n, chosen[n], cond, range(self.seeds))]

    def pareto_points(self, name: str, chosen: Point) -> list[Point]:
        """The Gamma grid at the tuned learning parameters of ``chosen``."""
        rest = tuple((k, v) for k, v in chosen if k != "Gamma")
        return [(("Gamma", float(g)), *rest) for g in self.gammas] if CONTENDERS[name].adaptive else []

    def pareto_noise_specs(self, chosen: Mapping[str, Point | None]) -> list[RunSpec]:
        return [s for n in self.contenders if chosen.get(n) is not None
                for pt in self.pareto_points(n, chosen[n])
                for s in self.runs(n, pt, "noise", self.tuning_seeds)]


def _stamped(lines: Sequence[str]) -> str:
    """A Markdown output's text, headed by the command and the FMU sources that wrote it."""
    return "\n".join([written_by("sdmrac compare"), "", *lines]) + "\n"


def _entries(store: RunStore, specs: Sequence[RunSpec]) -> list[Mapping[str, Any]]:
    return [store.entry(s) or {"key": s.key, "status": "failed", "error": "no stored run", "metrics": {}}
            for s in specs]


def score(store: RunStore, point: Point, specs: Sequence[RunSpec]) -> GridScore:
    """The :class:`GridScore` of a point from its stored runs."""
    s = summarize(_entries(store, specs))
    return GridScore(point, s.mean["rms_e_phi"], s.mean["chatter"], s.n_ok, len(specs))


def point_text(point: Point | None) -> str:
    if point is None:
        return "—"
    return ", ".join(f"{k} = {v:g}" for k, v in point) or "(no parameters)"


@dataclass
class CompareOutcome:
    tuning_report: ExecutionReport
    report: ExecutionReport
    selections: dict[str, Selection]
    written: list[Path]
    verdicts: dict[str, list[Verdict]]
    n_runs: int
    elapsed_s: float
    failures: list[str] = field(default_factory=list)  # "key: error" of every failed run
    diverged: list[str] = field(default_factory=list)  # "key: diverged at ..." (results)


def protocol_text(design: CompareDesign) -> str:
    learning = ", ".join(f"{k} in {list(v)}" for k, v in design.learning_grid)
    horizon = "each scenario's horizon" if design.stop_time is None else f"{design.stop_time:g} s"
    return (f"Protocol: tuning set = paper scenario, no noise, seeds {list(design.tuning_seeds)}; "
            f"grid Gamma in {[float(g) for g in design.gammas]} for every adaptive mode, and for DMRAC "
            f"and S-DMRAC also {learning}; per mode the smallest mean RMS e_phi (true state) among the "
            f"points whose tuning runs all stayed bounded and whose mean chatter (RMS step change of "
            f"delta_a, without the command steps) is <= {design.chatter_bound:g} rad/s^2 per step (ties: the first in grid order, "
            f"the smaller Gamma). Evaluation: seeds 0..{design.seeds - 1} (deterministic modes once "
            f"without noise), h = {design.step_size:g} s, {horizon}, Gauss-Seidel.")


# -------------------------------------------------------------------------------- outputs
def _tuning_outputs(design: CompareDesign, store: RunStore, out: Path,
                    selections: Mapping[str, Selection]) -> list[Path]:
    names = [n for n, _ in design.learning_grid]
    rows, md = [], []
    for name in design.contenders:
        if not CONTENDERS[name].adaptive:
            continue
        for pt in design.grid(name):
            sc = score(store, pt, design.runs(name, pt, "paper", design.tuning_seeds))
            values = dict(pt)
            chosen = selections[name].point == pt
            feasible = sc.complete and sc.chatter <= design.chatter_bound
            rows.append([name, values["Gamma"], *(values.get(n, "") for n in names), sc.n_ok, sc.n_runs,
                         csv_number(sc.rms_e_phi), csv_number(sc.chatter), int(feasible), int(chosen)])
            md.append([CONTENDERS[name].label, f"{values['Gamma']:g}",
                       *(f"{values[n]:g}" if n in values else "" for n in names), f"{sc.n_ok}/{sc.n_runs}",
                       format_number(sc.rms_e_phi), format_number(sc.chatter),
                       "yes" if feasible else "no", "**chosen**" if chosen else ""])
    written = [write_csv_rows(out / "tuning.csv", ["mode", "Gamma", *names, "n_ok", "n_runs",
                                                   "rms_e_phi_mean", "chatter_mean", "feasible", "chosen"],
                              rows)]
    text = ["# Tuning", "", protocol_text(design), "",
            markdown_table(["mode", "Gamma", *names, "ok runs", "mean RMS e_phi [rad]",
                            "mean chatter [rad/s^2 per step]", "feasible", ""], md),
            "Chosen per mode:", ""]
    text += [f"- {CONTENDERS[n].label}: {point_text(s.point)} ({s.reason})" for n, s in selections.items()]
    written.append(atomic_write_text(out / "tuning.md", _stamped(text)))
    return written


#: The held-out table's quantities: (metric, header).
HELDOUT = (("rms_e_phi", "RMS e_phi [rad]"), ("rms_e_phi_ref", "RMS phi - phi_ref [rad]"),
           ("max_e_phi", "max |e_phi| [rad]"), ("chatter", "chatter [rad/s^2 per step]"))


def _heldout_outputs(design: CompareDesign, store: RunStore, out: Path,
                     selections: Mapping[str, Selection]) -> list[Path]:
    rows, md = [], []
    for cond in design.conditions:
        for name in design.contenders:
            pt = selections[name].point
            if pt is None:
                md.append([cond, CONTENDERS[name].label, "not tuned", "", "", *([""] * len(HELDOUT))])
                continue
            entries = _entries(store, design.runs(name, pt, cond, range(design.seeds)))
            s = summarize(entries)
            rows.append([cond, name, point_text(pt), s.n_ok, s.n_diverged, s.n_failed,
                         *(csv_number(x) for m, _ in HELDOUT for x in (s.mean[m], s.std[m]))])
            md.append([cond, CONTENDERS[name].label, point_text(pt), f"{s.n_ok}/{len(entries)}",
                       s.n_diverged, *(mean_pm_std(s.mean[m], s.std[m]) for m, _ in HELDOUT)])
    written = [write_csv_rows(out / "heldout.csv",
                              ["condition", "mode", "tuned", "n_ok", "n_diverged", "n_failed",
                               *(f"{m}_{stat}" for m, _ in HELDOUT for stat in ("mean", "std"))], rows)]
    text = ["# Held-out evaluation", "", protocol_text(design), "",
            "Mean ± sample std over the successful runs (e_phi = phi_true - phi_m, with phi_m the "
            "controller's reference model, moved back by the hedge where the controller hedges; "
            "phi_ref is the unhedged reference model driven by r, so phi - phi_ref is how well the "
            "aircraft follows the command); a diverged run left the plant's validity bound and has "
            "no metrics.", "",
            markdown_table(["condition", "mode", "tuned", "ok runs", "diverged",
                            *(h for _, h in HELDOUT)], md),
            "Conditions:", ""]
    text += [f"- `{c}`: {CONDITIONS[c].description}" for c in design.conditions]
    written.append(atomic_write_text(out / "heldout.md", _stamped(text)))
    return written


def _actuator_outputs(design: CompareDesign, store: RunStore, out: Path,
                      selections: Mapping[str, Selection]) -> list[Path]:
    """``actuators.md`` / ``.csv``: per actuator condition and mode, each hedging variant's
    diverged runs, RMS ``phi - phi_ref`` (unhedged reference) and chatter."""
    rows, md = [], []
    for name, text, _ in ACTUATORS:
        variants = [v for v in HEDGING_VARIANTS if f"{name}_{v}" in design.conditions]
        if not variants:
            continue
        for contender in design.contenders:
            pt = selections[contender].point
            if pt is None:
                continue
            cells = []
            for v in variants:
                entries = _entries(store, design.runs(contender, pt, f"{name}_{v}", range(design.seeds)))
                s = summarize(entries)
                rows.append([name, v, contender, point_text(pt), s.n_ok, s.n_diverged, s.n_failed,
                             *(csv_number(x) for m in ("rms_e_phi_ref", "chatter")
                               for x in (s.mean[m], s.std[m]))])
                cell = f"{s.n_diverged}/{len(entries)} diverged"
                if s.n_ok:
                    cell += (f"; {mean_pm_std(s.mean['rms_e_phi_ref'], s.std['rms_e_phi_ref'])}; "
                             f"{format_number(s.mean['chatter'])}")
                cells.append(cell)
            md.append([text, CONTENDERS[contender].label, *cells])
    if not rows:
        return []
    written = [write_csv_rows(out / "actuators.csv",
                              ["actuator", "hedging", "mode", "tuned", "n_ok", "n_diverged", "n_failed",
                               "rms_e_phi_ref_mean", "rms_e_phi_ref_std", "chatter_mean", "chatter_std"],
                              rows)]
    text = ["# Actuator limits and delays, with and without hedging", "", protocol_text(design), "",
            "Each mode with its tuned point (tuned without any actuator limit). Per cell: diverged "
            "runs / runs; over the others the mean ± std of RMS phi_true - phi_ref [rad] against "
            "the unhedged reference model, and the mean chatter [rad/s^2 per step]. model: the "
            "controller is told its actuator (delta_a_limit, delta_a_rate_limit, delta_a_delay) "
            "and hedges with that model; measured: it is told nothing and hedges with the plant's "
            "delta_a_applied; off: no hedging (the controller before hedging).", "",
            markdown_table(["actuator", "mode", *(f"hedging = {v}" for v in HEDGING_VARIANTS)], md)]
    written.append(atomic_write_text(out / "actuators.md", _stamped(text)))
    return written


def _claim_p(v: Verdict) -> float:
    """The largest one-sided p of the claim's tests (the claim needs all of them)."""
    ps = [t.p_less for t in v.tests if not math.isnan(t.p_less)]
    return max(ps) if ps else math.nan


def _claims_outputs(design: CompareDesign, store: RunStore, out: Path,
                    selections: Mapping[str, Selection]) -> tuple[list[Path], dict[str, list[Verdict]]]:
    if selections.get("sdmrac", Selection(None, False, "")).point is None or \
            selections.get("dmrac", Selection(None, False, "")).point is None:
        return [], {}
    verdicts = {}
    for cond in design.conditions:
        cand = _entries(store, design.runs("sdmrac", selections["sdmrac"].point, cond, range(design.seeds)))
        ref = _entries(store, design.runs("dmrac", selections["dmrac"].point, cond, range(design.seeds)))
        verdicts[cond] = paper_verdicts(cand, ref, "S-DMRAC", "DMRAC")
    claims = [v.claim for v in next(iter(verdicts.values()))]
    md = [[cond, *(f"{v.status_text} (p = {format_number(_claim_p(v))})" for v in vs)]
          for cond, vs in verdicts.items()]
    first = next(iter(verdicts.values()))
    text = ["# The paper's claims in every condition (S-DMRAC vs DMRAC, each tuned)", "",
            protocol_text(design), "",
            "Each cell: the verdict and the largest one-sided p of the claim's tests "
            "(verdicts.py: Welch t-tests over seeds, paired for claim 4, p < 0.05).", "",
            markdown_table(["condition", *(f"claim {c}" for c in claims)], md), "Claims:", ""]
    text += [f"- {v.claim}: {v.statement}; {v.measure}" for v in first]
    written = [atomic_write_text(out / "claims.md", _stamped(text)),
               atomic_write_text(out / "claims.json", json.dumps(
                   {cond: [v.as_dict() for v in vs] for cond, vs in verdicts.items()}, indent=1) + "\n")]
    return written, verdicts


def _scale(ax, which: str, data: Sequence[Sequence[float]]) -> None:
    """Log scale on axis ``which`` ("x" or "y") with plain labels where the points span more
    than a decade; linear otherwise (a narrow log range would show no label at all)."""
    values = np.concatenate([np.asarray(d, float) for d in data]) if data else np.zeros(0)
    values = values[values > 0]
    if len(values) and values.max() > 10 * values.min():
        getattr(ax, f"set_{which}scale")("log")
        axis = getattr(ax, f"{which}axis")
        axis.set_major_locator(ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
        axis.set_major_formatter(ticker.FormatStrFormatter("%g"))
        axis.set_minor_formatter(ticker.NullFormatter())


def _pareto_figure(design: CompareDesign, store: RunStore, out: Path,
                   selections: Mapping[str, Selection]) -> Path:
    fig, axes = plt.subplots(1, 2, figsize=(12, 5), constrained_layout=True)
    for ax, cond, title in ((axes[0], "paper", "without noise (tuning runs)"),
                            (axes[1], "noise", "with sensor noise (0.01 rad, 0.05 rad/s)")):
        for i, name in enumerate(design.contenders):
            pt = selections[name].point
            if pt is None or not CONTENDERS[name].adaptive:
                continue
            xs, ys, gs = [], [], []
            for p in design.pareto_points(name, pt):
                sc = score(store, p, design.runs(name, p, cond, design.tuning_seeds))
                if sc.complete:
                    xs.append(sc.chatter)
                    ys.append(sc.rms_e_phi)
                    gs.append(dict(p)["Gamma"])
            learning = point_text(pt[1:]) if len(pt) > 1 else ""
            ax.plot(xs, ys, "o-", color=f"C{i}",
                    label=CONTENDERS[name].label + (f" ({learning})" if learning else ""))
            for x, y, g in zip(xs, ys, gs):
                ax.annotate(f"{g:g}", (x, y), textcoords="offset points", xytext=(3, 3), fontsize=7,
                            color=f"C{i}")
        if cond == "paper":
            ax.axvline(design.chatter_bound, color="0.5", ls="--", lw=0.8, label="chatter bound")
        points = [line.get_data() for line in ax.lines if line.get_marker() == "o"]
        _scale(ax, "x", [x for x, _ in points])
        _scale(ax, "y", [y for _, y in points])
        ax.set_xlabel("chatter: RMS step change of delta_a\n(command steps excluded) "
                      "[rad/s^2 per step]")
        ax.set_ylabel("RMS e_phi (true state) [rad]")
        ax.set_title(f"Gamma sweep {title}, seeds {list(design.tuning_seeds)}", fontsize=10)
        ax.grid(True, which="both", lw=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Tracking error against control chatter over Gamma (labels: Gamma); paper scenario")
    return save_figure(fig, out / "pareto.png")


def run_compare(design: CompareDesign, out: str | Path, fmus: Mapping[str, Path], workers: int = 2,
                scheduler: str | None = None) -> CompareOutcome:
    """Tune, then judge (or resume either) into ``out``, and write every output."""
    started = time.perf_counter()
    out = Path(out)
    store = RunStore(out)
    tuning = design.tuning_specs()
    tuning_report = execute(tuning, store, fmus, workers=workers, scheduler=scheduler)
    selections = {n: select([score(store, pt, design.runs(n, pt, "paper", design.tuning_seeds))
                             for pt in design.grid(n)], design.chatter_bound)
                  for n in design.contenders}
    chosen = {n: s.point for n, s in selections.items()}
    later = design.evaluation_specs(chosen) + design.pareto_noise_specs(chosen)
    every = list(dict.fromkeys(tuning + later))
    report = execute(every, store, fmus, workers=workers, scheduler=scheduler)
    written = (_tuning_outputs(design, store, out, selections)
               + _heldout_outputs(design, store, out, selections)
               + _actuator_outputs(design, store, out, selections))
    claims, verdicts = _claims_outputs(design, store, out, selections)
    written += claims + [_pareto_figure(design, store, out, selections)]
    diverged, failures = outcome_lines(_entries(store, every))
    return CompareOutcome(tuning_report, report, selections, written, verdicts, len(every),
                          time.perf_counter() - started, failures, diverged)
