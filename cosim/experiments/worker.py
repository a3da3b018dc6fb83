"""What runs inside a Dask worker: the per-worker setup and the task of one run.

Each worker writes the shipped FMUs once into its own local directory (keyed
by content hash, see :func:`materialize`) and instantiates its own FMU
instances for every run.  Torch is limited to one thread per worker: the
workers already use the cores, and more threads per worker would only
oversubscribe them.
"""
from __future__ import annotations

from pathlib import Path

from distributed import WorkerPlugin, get_worker

from .run import FmuBlob, digests, materialize, run_spec
from .spec import RunSpec
from .store import RunRecord


def limit_torch_threads() -> None:
    """``torch.set_num_threads(1)`` if torch is importable (else nothing)."""
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(1)


class SingleThreadTorch(WorkerPlugin):
    """Worker plugin: one torch thread in every worker (also in workers that join later)."""

    name = "sdmrac-single-thread-torch"

    def setup(self, worker) -> None:
        limit_torch_threads()


def run_on_worker(spec: RunSpec, blobs: tuple[FmuBlob, ...]) -> RunRecord:
    """The Dask task of one run: FMU files from the worker's cache, then :func:`run_spec`."""
    worker = get_worker()
    fmus = materialize(blobs, Path(worker.local_directory) / "sdmrac-fmus")
    return run_spec(spec, fmus, digests(blobs), worker=worker.address)
