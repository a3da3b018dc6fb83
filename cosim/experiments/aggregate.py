"""Mean and standard deviation over seeds, and the table writers.

A *summary* of a group of runs (one configuration, different seeds) gives,
for every quantity of :data:`QUANTITIES` (the per-run metrics plus
``wall_time_s``), the mean over the group's successful runs and the sample
standard deviation (``ddof = 1``; undefined, NaN, for fewer than two runs),
and how many runs diverged (a result without metrics) or failed.
A NaN metric of one run (e.g. a band without a command change) makes the
group's mean NaN: nothing is silently dropped.
"""
from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from ..results import atomic_write_text
from .metrics import METRICS, Metric

#: Wall time of one run [s], from its metadata (not recomputable from the data).
WALL_TIME = Metric("wall_time_s", "s", "wall time of one run, FMU instantiation to results")

#: Everything a summary reports, in table order.
QUANTITIES: tuple[Metric, ...] = (*METRICS, WALL_TIME)


def value_of(entry: Mapping[str, Any], name: str) -> float:
    """Quantity ``name`` of a stored run entry (``null`` -> NaN)."""
    raw = entry.get(name) if name == WALL_TIME.name else entry["metrics"].get(name)
    return float("nan") if raw is None else float(raw)


@dataclass(frozen=True)
class Summary:
    """Mean and sample std over the ``n_ok`` successful runs of a group; the others diverged or failed."""

    n_ok: int
    n_diverged: int
    n_failed: int
    mean: dict[str, float]
    std: dict[str, float]


def summarize(entries: Sequence[Mapping[str, Any]]) -> Summary:
    """:class:`Summary` of the stored entries of one group."""
    ok = [e for e in entries if e["status"] == "ok"]
    mean, std = {}, {}
    for q in QUANTITIES:
        values = np.array([value_of(e, q.name) for e in ok])
        mean[q.name] = float(np.mean(values)) if len(values) else math.nan
        std[q.name] = float(np.std(values, ddof=1)) if len(values) >= 2 else math.nan
    n_diverged = sum(e["status"] == "diverged" for e in entries)
    return Summary(len(ok), n_diverged, len(entries) - len(ok) - n_diverged, mean, std)


def format_number(x: float) -> str:
    """4 significant digits; ``"—"`` for NaN."""
    return "—" if math.isnan(x) else f"{x:.4g}"


def mean_pm_std(mean: float, std: float) -> str:
    """``"m ± s"``; only ``"m"`` when the std is undefined."""
    if math.isnan(std):
        return format_number(mean)
    return f"{format_number(mean)} ± {format_number(std)}"


def csv_number(x: float) -> str:
    """Exact (round-trip) text of a float; empty for NaN."""
    return "" if math.isnan(x) else repr(float(x))


def write_csv_rows(path: str | Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
    """A CSV file with ``header``, written atomically."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return atomic_write_text(path, buf.getvalue())


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A GitHub-flavoured markdown table (``|`` in cells escaped)."""
    def cells(row):
        return "| " + " | ".join(str(c).replace("|", "\\|") for c in row) + " |"
    lines = [cells(header), "|" + "|".join("---" for _ in header) + "|"]
    lines += [cells(r) for r in rows]
    return "\n".join(lines) + "\n"
