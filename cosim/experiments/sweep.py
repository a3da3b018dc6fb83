"""Parameter sweeps from a TOML file: the cartesian product of a grid, over seeds.

File format (every key but ``modes`` is optional; a grid key takes one value
or a list)::

    modes = ["mrac", "sdmrac"]       # controller modes
    seeds = 3                        # seeds 0..2, or a list such as [0, 4, 7]
    scenario = "paper"               # grid: scenario name(s)
    step_size = 0.01                 # grid: communication step(s) [s]
    Gamma = [1.0, 10.0]              # grid: adaptation rate(s) (default: the controller's)
    W_scale = [0.5, 1.0, 2.0]        # grid: scale of the plant's W* = W0..W5
    stop_time = 30.0                 # horizon [s] (default: each scenario's)
    algorithm = "gauss-seidel"       # master exchange order

    [controller]                     # fixed controller parameters
    features = 10
    [plant]                          # fixed plant parameters
    phi0 = 0.1

Modes without a random element (``baseline``, ``mrac``) run only with the
first seed.  Unknown keys, modes, scenarios or parameters and values of the
wrong kind raise :class:`SweepFileError` with a one-line message; values out
of a parameter's range (e.g. ``Gamma = -1``) make only those runs fail.

Outputs: ``runs.csv`` (one row per run with status, error and, for a run
whose closed loop diverged, the time it left the plant's bound),
``summary.csv`` and ``summary.md`` (mean ± std over seeds per configuration,
and how many runs diverged or failed).  A diverged run is a result (see
:mod:`.divergence`), a failed one a problem of the software or the setup.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from fmu_common.errors import SdmracError
from fmu_controller.config import ControllerConfig
from fmu_controller.modes import DETERMINISTIC_MODES

from ..results import atomic_write_text
from .aggregate import (QUANTITIES, csv_number, markdown_table, mean_pm_std, summarize, value_of,
                        write_csv_rows)
from .divergence import outcome_lines
from .execute import ExecutionReport, execute
from .spec import RunSpec, SpecError, make_spec
from .store import RunStore

#: Keys whose value may be a list: the grid.
GRID_KEYS = ("scenario", "step_size", "Gamma", "W_scale")
KNOWN_KEYS = ("modes", "seeds", *GRID_KEYS, "stop_time", "algorithm", "controller", "plant")
#: Columns that identify a configuration in the tables.
CONFIG_COLUMNS = ("mode", "scenario", "step_size", "Gamma", "W_scale")


class SweepFileError(SdmracError, ValueError):
    """The sweep file cannot be read or describes an invalid sweep (one-line message)."""


@dataclass(frozen=True)
class SweepPlan:
    """The expanded sweep: every run, in file order, and the fixed parameters."""

    specs: tuple[RunSpec, ...]
    fixed: dict[str, Any]
    seeds: tuple[int, ...]


def _as_list(source: str, key: str, value: Any) -> list[Any]:
    values = value if isinstance(value, list) else [value]
    if not values:
        raise SweepFileError(f"{source}: '{key}' is an empty list")
    return values


def _seeds(source: str, value: Any) -> tuple[int, ...]:
    if isinstance(value, int) and not isinstance(value, bool):
        if value < 1:
            raise SweepFileError(f"{source}: seeds = {value} must be at least 1")
        return tuple(range(value))
    if isinstance(value, list) and value and all(isinstance(s, int) and not isinstance(s, bool)
                                                 and s >= 0 for s in value):
        return tuple(dict.fromkeys(value))
    raise SweepFileError(f"{source}: seeds must be a positive integer N (seeds 0..N-1) or a "
                         f"non-empty list of non-negative integers, not {value!r}")


def plan_sweep(doc: Mapping[str, Any], source: str = "sweep") -> SweepPlan:
    """Check a parsed sweep document and expand it (see the module docstring)."""
    unknown = sorted(set(doc) - set(KNOWN_KEYS))
    if unknown:
        raise SweepFileError(f"{source}: unknown key(s) {', '.join(unknown)}; known: {', '.join(KNOWN_KEYS)}")
    if "modes" not in doc:
        raise SweepFileError(f"{source}: 'modes' is missing, e.g. modes = [\"mrac\", \"sdmrac\"]")
    modes = _as_list(source, "modes", doc["modes"])
    seeds = _seeds(source, doc.get("seeds", 1))
    for name in ("controller", "plant"):
        if not isinstance(doc.get(name, {}), dict):
            raise SweepFileError(f"{source}: [{name}] must be a table of parameter = value")
    controller, plant = dict(doc.get("controller", {})), dict(doc.get("plant", {}))
    if "Gamma" in doc and "Gamma" in controller:
        raise SweepFileError(f"{source}: Gamma is given both as a grid key and in [controller]")
    grid = {k: _as_list(source, k, doc[k]) for k in GRID_KEYS if k in doc}
    fixed = {k: doc[k] for k in ("stop_time", "algorithm") if k in doc}
    specs = []
    try:
        for mode in modes:
            for values in itertools.product(*grid.values()):
                point = dict(zip(grid, values))
                gamma = {"Gamma": point["Gamma"]} if "Gamma" in point else {}
                for seed in (seeds[:1] if mode in DETERMINISTIC_MODES else seeds):
                    specs.append(make_spec(
                        mode, seed, point.get("scenario", "paper"), point.get("step_size", 0.01),
                        fixed.get("stop_time"), fixed.get("algorithm", "gauss-seidel"),
                        {**controller, **gamma}, plant, point.get("W_scale", 1.0)))
    except SpecError as exc:
        raise SweepFileError(f"{source}: {exc}") from None
    return SweepPlan(tuple(specs), {**fixed, "controller": controller, "plant": plant}, seeds)


def load_sweep(path: str | Path) -> SweepPlan:
    """Read and expand a sweep TOML file."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SweepFileError(f"sweep file not found: {path}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SweepFileError(f"{path}: not valid TOML: {' '.join(str(exc).split())}") from None
    return plan_sweep(doc, str(path))


def config_values(spec: RunSpec) -> list[Any]:
    """The :data:`CONFIG_COLUMNS` of a run (``Gamma`` is the effective value)."""
    gamma = dict(spec.controller).get("Gamma", ControllerConfig.Gamma)
    return [spec.mode, spec.scenario, spec.step_size, gamma, spec.W_scale]


@dataclass
class SweepOutcome:
    report: ExecutionReport
    written: list[Path]
    failures: list[str]  # "key: error" of every failed run
    diverged: list[str]  # "key: diverged at t = ..." of every run whose loop diverged


def write_outputs(plan: SweepPlan, store: RunStore,
                  out: Path) -> tuple[list[Path], list[str], list[str]]:
    """``runs.csv``, ``summary.csv`` and ``summary.md`` from the stored runs;
    returns ``(paths, failures, diverged)``."""
    out = Path(out)
    entries = []
    for spec in plan.specs:
        entry = store.entry(spec)
        entries.append((spec, entry if entry is not None else
                        {"key": spec.key, "status": "failed", "error": "no stored run", "metrics": {}}))
    names = [q.name for q in QUANTITIES]
    run_rows = [[e["key"], *config_values(s), s.seed, s.stop_time, e["status"], e["error"] or "",
                 csv_number(e["divergence"]["time_s"]) if e["status"] == "diverged" else "",
                 *(csv_number(value_of(e, n)) if e["status"] == "ok" else "" for n in names)]
                for s, e in entries]
    written = [write_csv_rows(out / "runs.csv", ["key", *CONFIG_COLUMNS, "seed", "stop_time", "status",
                                                 "error", "diverged_at_s", *names], run_rows)]

    groups: dict[tuple, list] = {}
    for spec, entry in entries:
        groups.setdefault(spec.without_seed(), []).append((spec, entry))
    summary_rows, md_rows = [], []
    for members in groups.values():
        cfg = config_values(members[0][0])
        s = summarize([e for _, e in members])
        summary_rows.append([*cfg, s.n_ok, s.n_diverged, s.n_failed,
                             *(csv_number(x) for n in names for x in (s.mean[n], s.std[n]))])
        md_rows.append([*cfg, s.n_ok, s.n_diverged, s.n_failed,
                        *(mean_pm_std(s.mean[n], s.std[n]) for n in names)])
    written.append(write_csv_rows(out / "summary.csv",
                                  [*CONFIG_COLUMNS, "n_ok", "n_diverged", "n_failed",
                                   *(f"{n}_{stat}" for n in names for stat in ("mean", "std"))],
                                  summary_rows))
    diverged, failures = outcome_lines([e for _, e in entries])
    text = ["# Sweep summary", "",
            f"Mean ± sample std (ddof = 1) over seeds {list(plan.seeds)} of the successful runs; "
            f"{', '.join(DETERMINISTIC_MODES)} have no random element and run with seed "
            f"{plan.seeds[0]} only.", "",
            f"Fixed: {plan.fixed}", "",
            markdown_table([*CONFIG_COLUMNS, "n_ok", "n_diverged", "n_failed",
                            *(f"{q.name} [{q.unit}]" for q in QUANTITIES)], md_rows)]
    if diverged:
        text += ["Runs whose closed loop diverged (results, not in the statistics):", ""]
        text += [f"- {d}" for d in diverged] + [""]
    if failures:
        text += ["Failed runs:", ""] + [f"- {f}" for f in failures]
    written.append(atomic_write_text(out / "summary.md", "\n".join(text) + "\n"))
    return written, failures, diverged


def run_sweep(plan: SweepPlan, out: str | Path, fmus: Mapping[str, Path], workers: int = 2,
              scheduler: str | None = None) -> SweepOutcome:
    """Run (or resume) the sweep into ``out`` and write its tables."""
    out = Path(out)
    store = RunStore(out)
    report = execute(plan.specs, store, fmus, workers=workers, scheduler=scheduler)
    written, failures, diverged = write_outputs(plan, store, out)
    return SweepOutcome(report, written, failures, diverged)
