"""Experiments over many runs: the paper's comparison and parameter sweeps, on Dask.

``spec`` (what a run is) -> ``run`` (one run in this process) -> ``execute``
with ``worker`` / ``worker_path`` (many runs here or on a Dask cluster, with
``progress``) -> ``store`` (one file per run, an index, resume) ->
``metrics`` / ``aggregate`` / ``verdicts`` / ``figures`` (what the runs show)
-> ``paper`` / ``sweep`` (the two experiments) -> ``commands`` (``sdmrac
paper`` and ``sdmrac sweep``).
"""
