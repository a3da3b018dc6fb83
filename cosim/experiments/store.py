"""Results of an experiment on disk: one file per run plus an index.

Layout of a store folder::

    runs/<key>.npz   the recorded structured array ``data`` (rows so far for a
                     run that stopped) and ``meta``, a UTF-8 JSON entry: spec,
                     status ``ok``/``diverged``/``failed``, one-line error,
                     metrics, the divergence (time, state, bound), wall time,
                     SHA-256 of the FMUs that made it
    index.json       one entry per run of the experiment (status, error,
                     metrics), rewritten after every stored run

Every file is written atomically (:func:`cosim.results.atomic_write_bytes`),
so a crash never leaves a complete-looking half file.  A run is *done* when
its file reads back, says ``ok`` and was made by the same FMUs; a missing,
truncated or corrupt file, a failed run or a run of other FMUs is *pending*
and is run again, so re-running an interrupted sweep redoes only those.  A
*diverged* run (see :mod:`cosim.experiments.divergence`) is a result, not a
failure: it is done like an ``ok`` run, but has no metrics.
"""
from __future__ import annotations

import io
import json
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from ..results import atomic_write_bytes, atomic_write_text
from .spec import RunSpec

OK, DIVERGED, FAILED = "ok", "diverged", "failed"
STATUSES = (OK, DIVERGED, FAILED)
#: Statuses that are results of the experiment (as opposed to failures of the software).
RESULTS = (OK, DIVERGED)


@dataclass
class RunRecord:
    """The outcome of one run: ``data`` is the recorded array (partial if it failed)."""

    spec: RunSpec
    status: str
    data: np.ndarray
    metrics: dict[str, float] = field(default_factory=dict)
    error: str | None = None
    info: dict[str, Any] = field(default_factory=dict)  # wall_time_s [s], worker, fmu_sha256, ...

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"status {self.status!r} must be one of {STATUSES}")

    @property
    def ok(self) -> bool:
        return self.status == OK

    def entry(self) -> dict[str, Any]:
        """The JSON metadata entry (NaN metrics as ``null``)."""
        return {"key": self.spec.key, "spec": self.spec.as_dict(), "status": self.status,
                "error": self.error, "rows": int(len(self.data)),
                "metrics": {k: _json_float(v) for k, v in self.metrics.items()}, **self.info}


def _read_member(path: Path, member: str) -> np.ndarray | None:
    """One array of an ``.npz`` file, or ``None`` if the file is missing, truncated or corrupt."""
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as f:
            return f[member]
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None


def _json_float(x: float) -> float | None:
    return None if math.isnan(x) else float(x)


def _float(x: float | None) -> float:
    return float("nan") if x is None else float(x)


class RunStore:
    """A folder of run files and the index of an experiment (see the module docstring)."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.runs_dir = self.root / "runs"
        self._entries: dict[str, dict[str, Any]] = {}

    def path(self, spec: RunSpec) -> Path:
        return self.runs_dir / f"{spec.key}.npz"

    def save(self, record: RunRecord) -> Path:
        """Write the run's file atomically."""
        entry = record.entry()
        meta = np.frombuffer(json.dumps(entry, sort_keys=True).encode("utf-8"), dtype=np.uint8)
        buf = io.BytesIO()
        np.savez_compressed(buf, data=record.data, meta=meta)
        path = atomic_write_bytes(self.path(record.spec), buf.getvalue())
        self._entries[record.spec.key] = entry
        return path

    def entry(self, spec: RunSpec) -> dict[str, Any] | None:
        """The stored metadata entry of ``spec``, or ``None`` if there is no readable file."""
        key = spec.key
        if key not in self._entries:
            meta = _read_member(self.path(spec), "meta")
            try:
                entry = json.loads(meta.tobytes().decode("utf-8")) if meta is not None else None
            except ValueError:  # also UnicodeDecodeError
                entry = None
            if not isinstance(entry, dict) or entry.get("key") != key or entry.get("status") not in STATUSES:
                return None
            self._entries[key] = entry
        return self._entries[key]

    def load(self, spec: RunSpec) -> RunRecord | None:
        """The full record of ``spec`` (data included), or ``None`` if unreadable."""
        entry = self.entry(spec)
        if entry is None:
            return None
        data = _read_member(self.path(spec), "data")
        if data is None:
            self._entries.pop(spec.key, None)
            return None
        fixed = {"key", "spec", "status", "error", "rows", "metrics"}
        return RunRecord(spec, entry["status"], data,
                         {k: _float(v) for k, v in entry["metrics"].items()}, entry["error"],
                         {k: v for k, v in entry.items() if k not in fixed})

    def is_done(self, spec: RunSpec, fmu_sha256: Mapping[str, str]) -> bool:
        """Whether ``spec`` has a result (``ok`` or ``diverged``) made by FMUs with these digests
        (and its data reads)."""
        entry = self.entry(spec)
        if entry is None or entry["status"] not in RESULTS or entry.get("fmu_sha256") != dict(fmu_sha256):
            return False
        return self.load(spec) is not None  # also reads the data: a corrupt member is not done

    def pending(self, specs: Iterable[RunSpec], fmu_sha256: Mapping[str, str]) -> list[RunSpec]:
        """The specs that still have to run (see :meth:`is_done`)."""
        return [s for s in specs if not self.is_done(s, fmu_sha256)]

    def write_index(self, specs: Iterable[RunSpec]) -> Path:
        """Rewrite ``index.json``: one entry per spec, status ``missing`` where there is no file."""
        runs = []
        for spec in specs:
            entry = self.entry(spec)
            runs.append(entry if entry is not None else
                        {"key": spec.key, "spec": spec.as_dict(), "status": "missing",
                         "error": None, "metrics": {}})
        counts = {s: sum(r["status"] == s for r in runs) for s in (*STATUSES, "missing")}
        return atomic_write_text(self.root / "index.json",
                                 json.dumps({"counts": counts, "runs": runs}, indent=1,
                                            sort_keys=True) + "\n")
