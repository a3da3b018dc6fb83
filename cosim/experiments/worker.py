"""What runs inside a Dask worker: the task of one run.

Each worker writes the shipped FMUs once into its own local directory (keyed
by content hash, see :func:`materialize`) and instantiates its own FMU
instances for every run.
"""
from __future__ import annotations

from pathlib import Path

from distributed import get_worker

from .run import FmuBlob, digests, materialize, run_spec
from .spec import RunSpec
from .store import RunRecord


def run_on_worker(spec: RunSpec, blobs: tuple[FmuBlob, ...]) -> RunRecord:
    """The Dask task of one run: FMU files from the worker's cache, then :func:`run_spec`."""
    worker = get_worker()
    fmus = materialize(blobs, Path(worker.local_directory) / "sdmrac-fmus")
    return run_spec(spec, fmus, digests(blobs), worker=worker.address)
