"""The paper's experiment: S-DMRAC against DMRAC (plus oracle MRAC and the baseline) over seeds.

Modes ``sdmrac``, ``dmrac``, ``mrac`` (oracle wing-rock basis) and
``baseline`` on scenario ``paper`` at ``h = 0.01 s``.  The deep modes run
for seeds ``0..N-1`` (the seed sets the network's initialisation and the
feature draws); ``mrac`` and ``baseline`` have no random element, so they
run once, with seed 0, and their standard deviation is undefined.

Outputs in the output folder (besides the store's ``runs/`` and
``index.json``):

* ``fig1_states.png``, ``fig2_uncertainty.png``, ``fig3_weights.png`` — the
  paper's three figures from every seed of S-DMRAC and DMRAC: the spread over
  the seeds and each claim's measure per seed (:mod:`.figures`);
* ``metrics.md`` / ``metrics.csv`` — mean ± std over seeds of every metric
  and of the wall time, per mode;
* ``verdicts.md`` / ``verdicts.json`` — one verdict per claim
  (:mod:`cosim.experiments.verdicts`).

Every number is computed from the stored run files, so the tables can be
checked (or regenerated) from ``runs/`` alone.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from fmu_controller.modes import MODES, mode_info, mode_label

from ..build import written_by
from ..results import atomic_write_text
from .aggregate import QUANTITIES, csv_number, markdown_table, mean_pm_std, summarize, write_csv_rows
from .divergence import Divergence, outcome_lines
from .execute import ExecutionReport, execute
from .figures import CANDIDATE_COLOR, REFERENCE_COLOR, Runs, plot_states, plot_uncertainty, plot_weights
from .protocol import SEEDS
from .spec import RunSpec, SpecError, make_spec
from .store import RunStore
from .verdicts import Verdict, paper_verdicts, verdicts_markdown

#: The candidate first, then the others from the most to the least elaborate.
PAPER_MODES: tuple[str, ...] = tuple(reversed(MODES))

MODE_LABELS: dict[str, str] = {m: mode_label(m) for m in MODES}


@dataclass(frozen=True)
class PaperDesign:
    """Which runs the experiment makes; ``candidate`` is compared against ``reference``.

    ``stop_time = None`` is the scenario's horizon [s]; a shorter one makes a
    quick check (claim 4 needs the horizon to reach past the first command change).
    """

    seeds: int = SEEDS
    stop_time: float | None = None
    modes: tuple[str, ...] = PAPER_MODES
    candidate: str = "sdmrac"
    reference: str = "dmrac"
    scenario: str = "paper"
    step_size: float = 0.01

    def __post_init__(self) -> None:
        if not isinstance(self.seeds, int) or self.seeds < 1:
            raise SpecError(f"seeds = {self.seeds!r} must be a positive integer")
        if self.candidate == self.reference or not {self.candidate, self.reference} <= set(self.modes):
            raise SpecError(f"candidate {self.candidate!r} and reference {self.reference!r} must be "
                            f"two different modes of {self.modes}")
        self.specs()  # checks the names and the horizon

    def seeds_of(self, mode: str) -> range:
        """Seeds run for ``mode``: only 0 for the deterministic modes."""
        return range(self.seeds) if mode_info(mode).random else range(1)

    def mode_specs(self, mode: str) -> list[RunSpec]:
        return [make_spec(mode, seed, self.scenario, self.step_size, self.stop_time)
                for seed in self.seeds_of(mode)]

    def specs(self) -> list[RunSpec]:
        return [s for mode in self.modes for s in self.mode_specs(mode)]

    def seeds_note(self) -> str:
        stochastic = [m for m in self.modes if mode_info(m).random]
        deterministic = [m for m in self.modes if not mode_info(m).random]
        parts = []
        if stochastic:
            parts.append(f"{', '.join(stochastic)}: seeds 0..{self.seeds - 1}")
        if deterministic:
            parts.append(f"{', '.join(deterministic)}: no random element (the seed changes nothing), "
                         f"run once with seed 0, so their std is undefined (—)")
        return "; ".join(parts)


@dataclass
class PaperOutcome:
    report: ExecutionReport
    written: list[Path]
    verdicts: list[Verdict]
    failures: list[str]  # "key: error" of every failed run
    diverged: list[str]  # "key: diverged at t = ..." of every run whose loop diverged


def _entries(store: RunStore, specs: list[RunSpec]) -> list[Mapping[str, Any]]:
    out = []
    for spec in specs:
        entry = store.entry(spec)
        out.append(entry if entry is not None else
                   {"key": spec.key, "status": "failed", "error": "no stored run", "metrics": {}})
    return out


def _mode_runs(store: RunStore, design: PaperDesign, mode: str, color: str) -> Runs:
    """Every successful seed of ``mode`` for the figures; the note says why the first seed is
    missing when none succeeded."""
    seeds, data, metrics, notes = [], [], [], []
    for spec in design.mode_specs(mode):
        record = store.load(spec)
        if record is None:
            notes.append(f"seed {spec.seed}: no stored run")
        elif record.status == "diverged":
            notes.append(f"seed {spec.seed}: {Divergence(**record.info['divergence']).describe()}")
        elif not record.ok:
            notes.append(f"seed {spec.seed}: {record.error or 'failed'}")
        else:
            seeds.append(spec.seed)
            data.append(record.data)
            metrics.append(record.metrics)
    return Runs(MODE_LABELS[mode], color, seeds, data, metrics, notes[0] if notes and not data else "")


def stamp() -> str:
    """The first line of the Markdown outputs (:func:`cosim.build.written_by`)."""
    return written_by("sdmrac paper")


def write_outputs(design: PaperDesign, store: RunStore,
                  out: Path) -> tuple[list[Path], list[Verdict], list[str], list[str]]:
    """Figures, tables and verdicts from the stored runs; returns
    ``(paths, verdicts, failures, diverged)``."""
    out = Path(out)
    by_mode = {m: _entries(store, design.mode_specs(m)) for m in design.modes}
    summaries = {m: summarize(e) for m, e in by_mode.items()}
    diverged, failures = outcome_lines([e for es in by_mode.values() for e in es])

    cand = _mode_runs(store, design, design.candidate, CANDIDATE_COLOR)
    ref = _mode_runs(store, design, design.reference, REFERENCE_COLOR)
    horizon = design.mode_specs(design.candidate)[0].stop_time
    where = f"scenario '{design.scenario}', h = {design.step_size:g} s, {horizon:g} s"
    c_label, r_label = MODE_LABELS[design.candidate], MODE_LABELS[design.reference]
    written = [
        plot_states(cand, ref, f"Claim 1, tracking and oscillation: {c_label} vs {r_label} ({where})",
                    out / "fig1_states.png"),
        plot_uncertainty(cand, ref, f"Claims 2 and 4, uncertainty estimate and band: {c_label} vs "
                                    f"{r_label} ({where})",
                         out / "fig2_uncertainty.png"),
        plot_weights(cand, ref, f"Claim 3, outer-layer weights W: {c_label} vs {r_label} ({where})",
                     out / "fig3_weights.png"),
    ]

    rows = [[m, q.name, q.unit, s.n_ok, s.n_diverged, s.n_failed, csv_number(s.mean[q.name]),
             csv_number(s.std[q.name])] for m, s in summaries.items() for q in QUANTITIES]
    written.append(write_csv_rows(out / "metrics.csv", ["mode", "quantity", "unit", "n_ok", "n_diverged",
                                                        "n_failed", "mean", "std"], rows))
    header = ["quantity [unit]", *(f"{MODE_LABELS[m]} (n = {summaries[m].n_ok})" for m in design.modes)]
    table = [[f"{q.name} [{q.unit}]", *(mean_pm_std(summaries[m].mean[q.name], summaries[m].std[q.name])
                                        for m in design.modes)] for q in QUANTITIES]
    text = [stamp(), "", f"# Paper experiment: {c_label} vs {r_label}", "",
            f"Scenario '{design.scenario}', h = {design.step_size:g} s, horizon {horizon:g} s, "
            f"Gauss-Seidel. Mean ± sample std (ddof = 1) over seeds of the successful runs.", "",
            f"Seeds: {design.seeds_note()}.", "", markdown_table(header, table),
            "Definitions:", ""]
    text += [f"- `{q.name}` [{q.unit}]: {q.definition}" for q in QUANTITIES]
    if diverged:
        text += ["", "Runs whose closed loop diverged (results, not in the statistics):", ""]
        text += [f"- {d}" for d in diverged]
    if failures:
        text += ["", "Failed runs (not in the statistics):", ""] + [f"- {f}" for f in failures]
    written.append(atomic_write_text(out / "metrics.md", "\n".join(text) + "\n"))

    verdicts = paper_verdicts(by_mode[design.candidate], by_mode[design.reference], c_label, r_label)
    written.append(atomic_write_text(out / "verdicts.md", stamp() + "\n\n" + verdicts_markdown(verdicts)))
    written.append(atomic_write_text(out / "verdicts.json", json.dumps(
        [v.as_dict() for v in verdicts], indent=1) + "\n"))
    return written, verdicts, failures, diverged


def run_paper(design: PaperDesign, out: str | Path, fmus: Mapping[str, Path], workers: int = 2,
              scheduler: str | None = None) -> PaperOutcome:
    """Run (or resume) the experiment into ``out`` and write its outputs."""
    out = Path(out)
    store = RunStore(out)
    report = execute(design.specs(), store, fmus, workers=workers, scheduler=scheduler)
    written, verdicts, failures, diverged = write_outputs(design, store, out)
    return PaperOutcome(report, written, verdicts, failures, diverged)
