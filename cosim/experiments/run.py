"""One run of a :class:`RunSpec` in this process, and the FMU files it needs.

:func:`run_spec` co-simulates the spec through :func:`cosim.system.closed_loop`
and turns every outcome into a :class:`RunRecord`: ``ok`` with metrics,
``diverged`` with the time and the bound (:mod:`.divergence`), or ``failed``
with a one-line error (both with the rows recorded before the stop).
Only a user interrupt is not a result: it propagates as ``KeyboardInterrupt``.

FMUs travel to other processes as :class:`FmuBlob` (bytes + SHA-256) and are
written back to files by :func:`materialize`, once per content hash.
"""
from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from fmu_common.scenarios import get_scenario

from ..master import SimulationError
from ..results import atomic_write_bytes
from ..system import closed_loop
from .divergence import divergence
from .metrics import run_metrics
from .spec import RunSpec
from .store import RunRecord

#: Fields of the master's metadata kept with each run.
_MASTER_FIELDS = ("algorithm", "order", "start_time", "stop_time", "step_size")


@dataclass(frozen=True)
class FmuBlob:
    """An FMU file as bytes, for shipping to workers."""

    role: str
    name: str
    sha256: str
    data: bytes


def read_fmus(paths: Mapping[str, Path]) -> tuple[FmuBlob, ...]:
    """Read ``{role: path}`` once into blobs."""
    blobs = []
    for role, path in paths.items():
        data = Path(path).read_bytes()
        blobs.append(FmuBlob(role, Path(path).name, hashlib.sha256(data).hexdigest(), data))
    return tuple(blobs)


def digests(blobs: tuple[FmuBlob, ...]) -> dict[str, str]:
    """``{role: sha256}`` of the blobs: the FMUs' identity stored with every run."""
    return {b.role: b.sha256 for b in blobs}


def materialize(blobs: tuple[FmuBlob, ...], folder: Path) -> dict[str, Path]:
    """Write each blob to ``folder/<sha256[:16]>/<name>`` unless it is there; ``{role: path}``."""
    paths = {}
    for b in blobs:
        path = Path(folder) / b.sha256[:16] / b.name
        if not path.is_file():
            atomic_write_bytes(path, b.data)  # atomic: concurrent tasks never see half a file
        paths[b.role] = path
    return paths


def one_line(exc: BaseException) -> str:
    """``"Type: message"`` with all whitespace runs collapsed to single spaces."""
    text = str(exc)
    if not isinstance(exc, SimulationError):
        text = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return " ".join(text.split())


def run_spec(spec: RunSpec, fmus: Mapping[str, Path], fmu_sha256: Mapping[str, str],
             worker: str = "in-process") -> RunRecord:
    """Co-simulate ``spec`` with the plant and controller FMUs in ``fmus``.

    ``info`` of the record: ``wall_time_s`` (instantiation to results, s),
    ``worker``, ``fmu_sha256`` and the master's settings.  Any exception of the
    run (SimulationError, MasterError, an error computing the metrics, ...)
    makes a ``failed`` record, unless the plant refused a step because its state would
    leave its validity bound (``diverged``, with ``info["divergence"]``); an interrupt by the user raises
    ``KeyboardInterrupt``.
    """
    info = {"worker": worker, "fmu_sha256": dict(fmu_sha256)}
    started = time.perf_counter()
    data = np.zeros(0, dtype=[("time", "f8")])
    try:
        sim = closed_loop(fmus, get_scenario(spec.scenario), spec.controller_values(),
                          spec.plant_values(), spec.algorithm)
        result = sim.run(spec.stop_time, spec.step_size)
        data = result.data
        metrics = run_metrics(data, spec.reference_model(), spec.step_size)
    except SimulationError as exc:
        if exc.interrupted:
            raise KeyboardInterrupt from None
        info["wall_time_s"] = time.perf_counter() - started
        diverged = divergence(exc.result.log, exc.result.data, spec.step_size)
        if diverged is not None:
            info["divergence"] = diverged.as_dict()
            return RunRecord(spec, "diverged", exc.result.data, info=info)
        return RunRecord(spec, "failed", exc.result.data, error=one_line(exc), info=info)
    except Exception as exc:  # noqa: BLE001 - any failure of one run is that run's result
        info["wall_time_s"] = time.perf_counter() - started
        return RunRecord(spec, "failed", data, error=one_line(exc), info=info)
    info["wall_time_s"] = time.perf_counter() - started
    info["master"] = {k: result.metadata[k] for k in _MASTER_FIELDS}
    return RunRecord(spec, "ok", data, metrics, info=info)
