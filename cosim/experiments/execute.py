"""Run a list of specs and store each result as soon as it is there.

Executors:

* ``workers >= 1`` (default 2): an embedded Dask ``LocalCluster`` with that
  many single-threaded worker processes, started and closed here;
* ``scheduler="tcp://host:port"``: an existing Dask cluster (its workers
  need this project and its dependencies importable);
* ``workers = 0``: sequentially in this process (tests, debugging).

The FMU files are read once and shipped to the workers as bytes.  Specs that
the store already has (see :meth:`RunStore.is_done`) are skipped, so running
the same list again after an interruption only runs what is missing.
Results are stored as they complete; on Ctrl-C the finished ones stay
stored, the cluster is closed and ``KeyboardInterrupt`` propagates after a
message saying how to resume.
"""
from __future__ import annotations

import contextlib
import logging
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from fmu_common.errors import SdmracError

from ..progress import RunsProgress
from .run import FmuBlob, digests, one_line, read_fmus, run_spec
from .spec import RunSpec
from .store import FAILED, RunRecord, RunStore

#: How often the Dask loop looks for finished runs and refreshes the progress line [s].
POLL_S = 0.2


class ExecutionError(SdmracError, ValueError):
    """The executor cannot be set up as asked (bad worker count or scheduler address)."""


@dataclass
class ExecutionReport:
    """What :func:`execute` did: keys of the runs it ran and of those it found done."""

    executed: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    elapsed_s: float = 0.0


def _unique(specs: Sequence[RunSpec]) -> list[RunSpec]:
    return list(dict.fromkeys(specs))


def execute(specs: Sequence[RunSpec], store: RunStore, fmus: Mapping[str, Path],
            workers: int = 2, scheduler: str | None = None,
            progress: Callable[[int], RunsProgress] = RunsProgress) -> ExecutionReport:
    """Run the pending ``specs`` and store their records; the index is rewritten after each.

    ``fmus``: ``{"plant": path, "controller": path}``; ``progress(total)``
    makes the progress reporter.  Returns an :class:`ExecutionReport`.
    """
    if scheduler is None and (not isinstance(workers, int) or workers < 0):
        raise ExecutionError(f"workers = {workers!r} must be 0 (in this process) or a positive integer")
    if scheduler is not None and not scheduler.startswith(("tcp://", "tls://", "inproc://", "ucx://")):
        raise ExecutionError(f"scheduler {scheduler!r} must be an address like tcp://host:8786")
    specs = _unique(specs)
    blobs = read_fmus(fmus)
    todo = store.pending(specs, digests(blobs))
    pending = set(todo)
    report = ExecutionReport(skipped=[s.key for s in specs if s not in pending])
    started = time.perf_counter()
    line = progress(len(todo))

    def keep(record: RunRecord) -> None:
        store.save(record)
        store.write_index(specs)
        report.executed.append(record.spec.key)
        if record.status == FAILED:
            report.failed.append(record.spec.key)
        line.update(record.status)

    try:
        if todo and scheduler is None and workers == 0:
            _run_here(todo, fmus, digests(blobs), keep)
        elif todo:
            _run_on_dask(todo, blobs, keep, line, workers, scheduler)
    except KeyboardInterrupt:
        line.close()
        print(f"interrupted: {len(report.executed)} of {len(todo)} runs finished and are stored "
              f"in {store.root}; run the same command again to run only the rest",
              file=sys.stderr)
        raise
    finally:
        store.write_index(specs)
    line.close()
    report.elapsed_s = time.perf_counter() - started
    return report


def _run_here(todo: list[RunSpec], fmus: Mapping[str, Path], sha: dict[str, str],
              keep: Callable[[RunRecord], None]) -> None:
    """Sequentially in this process, on the FMU files themselves."""
    for spec in todo:
        keep(run_spec(spec, fmus, sha))


@contextlib.contextmanager
def local_cluster(workers: int) -> Iterator[Any]:
    """An embedded Dask ``LocalCluster``, closed on exit.

    ``workers`` processes with one thread each, no dashboard and no
    statistical profiler (it samples the worker thread's stack every 10 ms,
    which slowed a run's Python-heavy stepping loop by about a third here).
    The worker processes are started with SIGINT ignored: Ctrl-C in a
    terminal signals the whole process group, and only this process should
    act on it (cancel the runs, close the cluster in order) rather than every
    worker dying with a traceback.  A Ctrl-C during the few seconds of the
    start is therefore ignored.  Workers preload :mod:`.worker_path`.
    """
    import dask
    from distributed import LocalCluster

    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        with dask.config.set({"distributed.worker.profile.enabled": False}):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.ERROR,
                                   preload=["cosim.experiments.worker_path"])
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)
    with cluster:
        yield cluster


@contextlib.contextmanager
def dask_client(workers: int, scheduler: str | None) -> Iterator[Any]:
    """A Dask client of the cluster at ``scheduler``, or of a new :func:`local_cluster`."""
    from distributed import Client

    with contextlib.ExitStack() as stack:
        if scheduler is None:
            client = stack.enter_context(Client(stack.enter_context(local_cluster(workers))))
        else:
            try:
                client = stack.enter_context(Client(scheduler, timeout=10))
            except OSError as exc:
                raise ExecutionError(f"cannot connect to the Dask scheduler at {scheduler}: "
                                     f"{one_line(exc)}") from None
        yield client


def _run_on_dask(todo: list[RunSpec], blobs: tuple[FmuBlob, ...],
                 keep: Callable[[RunRecord], None], line: RunsProgress, workers: int,
                 scheduler: str | None) -> None:
    """One task per spec; records are kept in the order they complete."""
    from distributed import as_completed

    from .worker import run_on_worker

    with dask_client(workers, scheduler) as client:
        [shipped] = client.scatter([blobs], broadcast=True)
        futures = {client.submit(run_on_worker, spec, shipped, key=f"sdmrac-run-{spec.key}",
                                 pure=False): spec for spec in todo}
        try:
            done = as_completed(futures)
            while not done.is_empty():
                if not done.has_ready():
                    time.sleep(POLL_S)
                    line.refresh()
                    continue
                for future in done.next_batch(block=False):
                    keep(_record_of(future, futures[future]))
        except KeyboardInterrupt:
            client.cancel(list(futures))
            raise


def _record_of(future, spec: RunSpec) -> RunRecord:
    """The task's record, or a failed record if the task itself died (e.g. a lost worker)."""
    try:
        return future.result()
    except Exception as exc:  # noqa: BLE001 - the run failed outside run_spec
        return RunRecord(spec, "failed", np.zeros(0, dtype=[("time", "f8")]),
                         error=f"task failed: {one_line(exc)}", info={})
