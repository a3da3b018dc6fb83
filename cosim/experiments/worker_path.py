"""Dask worker preload: this project's own packages first on ``sys.path``.

A worker process of the embedded cluster inherits its parent's ``sys.path``.
In a process that has instantiated pythonfmu FMUs, that path also lists the
FMUs' extracted ``resources`` folders, and those hold copies, possibly of
other versions, of ``fmu_common``, ``fmu_plant`` and ``fmu_controller``;
without this preload a worker could import those instead of the project's.
This module imports nothing of the project itself.
"""
from __future__ import annotations

import sys
from pathlib import Path

#: The folder that holds ``cosim`` and the ``fmu_*`` packages.
ROOT = str(Path(__file__).resolve().parents[2])


def dask_setup(worker) -> None:
    """Called by Dask when the worker starts, before it runs anything of ours."""
    if sys.path[:1] != [ROOT]:
        sys.path.insert(0, ROOT)
