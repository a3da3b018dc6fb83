"""Executing specs: in this process and on a Dask LocalCluster, resume, interrupts, failures."""
from __future__ import annotations

import io
import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import psutil
import pytest

from cosim.experiments.execute import ExecutionError, execute, local_cluster
from cosim.experiments.run import run_spec
from cosim.experiments.spec import make_spec
from cosim.experiments.store import RunStore
from cosim.progress import RunsProgress

pytestmark = pytest.mark.slow  # Dask clusters

ROLES = ("plant", "controller")


@pytest.fixture
def loop_fmus(fmus):
    return {role: fmus[role] for role in ROLES}


def gamma_specs(*gammas, stop_time=5.0):
    return [make_spec("mrac", controller={"Gamma": g}, stop_time=stop_time) for g in gammas]


class InterruptAfterFirst(RunsProgress):
    """A progress reporter that presses Ctrl-C as soon as the first run is stored."""

    def update(self, status: str) -> None:
        super().update(status)
        raise KeyboardInterrupt


def test_resume_runs_only_the_missing_and_the_corrupt_runs(loop_fmus, tmp_path):
    specs = gamma_specs(1.0, 5.0, 10.0)
    store = RunStore(tmp_path)
    first = execute(specs, store, loop_fmus, workers=0)
    assert first.executed == [s.key for s in specs] and first.skipped == [] and first.failed == []
    kept = store.path(specs[0]).stat().st_mtime_ns
    store.path(specs[1]).unlink()
    data = store.path(specs[2]).read_bytes()
    store.path(specs[2]).write_bytes(data[:1000])
    again = execute(specs, RunStore(tmp_path), loop_fmus, workers=0)
    assert again.executed == [specs[1].key, specs[2].key] and again.skipped == [specs[0].key]
    assert store.path(specs[0]).stat().st_mtime_ns == kept  # not rewritten
    assert execute(specs, RunStore(tmp_path), loop_fmus, workers=0).executed == []


def test_a_failed_run_is_recorded_with_its_error_and_retried_next_time(loop_fmus, tmp_path):
    specs = gamma_specs(-1.0, 10.0)
    store = RunStore(tmp_path)
    report = execute(specs, store, loop_fmus, workers=0)
    assert report.failed == [specs[0].key]
    bad, good = store.load(specs[0]), store.load(specs[1])
    assert bad.status == "failed" and "controller failed at t = 0 s during initialize" in bad.error
    assert "Gamma = -1" in bad.error and "\n" not in bad.error and bad.metrics == {}
    assert good.ok and good.metrics["rms_e_phi"] > 0
    assert execute(specs, store, loop_fmus, workers=0).executed == [specs[0].key]


def test_deterministic_modes_do_not_depend_on_the_seed(loop_fmus):
    for mode in ("baseline", "mrac"):
        a, b = (run_spec(make_spec(mode, seed, stop_time=25.0), loop_fmus, {}) for seed in (0, 7))
        assert a.ok and b.ok and np.array_equal(a.data, b.data), mode


def test_interrupt_keeps_the_finished_runs_and_says_how_to_resume(loop_fmus, tmp_path, capsys):
    specs = gamma_specs(1.0, 5.0, 10.0)
    store = RunStore(tmp_path)
    with pytest.raises(KeyboardInterrupt):
        execute(specs, store, loop_fmus, workers=0, progress=InterruptAfterFirst)
    err = capsys.readouterr().err
    assert "interrupted: 1 of 3 runs finished" in err and "run the same command again" in err
    assert RunStore(tmp_path).pending(specs, _sha(store, specs[0])) == specs[1:]
    assert execute(specs, RunStore(tmp_path), loop_fmus, workers=0).executed == [s.key for s in specs[1:]]


def _sha(store, spec):
    return store.entry(spec)["fmu_sha256"]


def test_ctrl_c_during_a_run_stops_it_without_recording_it_as_failed(loop_fmus, tmp_path):
    """A real SIGINT while the second run steps: the master stops it, nothing is recorded for it."""
    script = textwrap.dedent(f"""
        import os, signal, sys, threading
        from pathlib import Path
        from cosim.experiments.execute import execute
        from cosim.progress import RunsProgress
        from cosim.experiments.spec import make_spec
        from cosim.experiments.store import RunStore

        class SigintSoon(RunsProgress):
            def update(self, status):
                super().update(status)
                threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT)).start()

        signal.signal(signal.SIGINT, signal.default_int_handler)  # even if started with SIGINT ignored
        specs = [make_spec("mrac", stop_time=1.0)] + [
            make_spec("mrac", controller={{"Gamma": g}}, stop_time=100.0) for g in (1.0, 2.0)]
        fmus = {{role: Path(path) for role, path in {({r: str(p) for r, p in loop_fmus.items()})!r}.items()}}
        try:
            execute(specs, RunStore({str(tmp_path)!r}), fmus, workers=0, progress=SigintSoon)
        except KeyboardInterrupt:
            sys.exit(130)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                          cwd=os.getcwd())
    assert proc.returncode == 130, proc.stderr
    assert "interrupted: 1 of 3 runs finished" in proc.stderr
    assert sorted(p.name.split("-")[0] for p in (tmp_path / "runs").glob("*.npz")) == ["mrac"]
    assert '"failed": 0' in (tmp_path / "index.json").read_text()


def test_a_dask_cluster_at_a_scheduler_address_gives_the_in_process_numbers(loop_fmus, tmp_path,
                                                                           monkeypatch):
    # An FMU's extracted resources (with its own copy of fmu_plant) ahead on sys.path, as
    # pythonfmu leaves them in a process that ran FMUs: the workers must not import it.
    stale = tmp_path / "stale-fmu-resources" / "fmu_plant"
    stale.mkdir(parents=True)
    (stale / "__init__.py").write_text('raise ImportError("a stale copy of fmu_plant")\n')
    monkeypatch.syspath_prepend(str(stale.parent))
    specs = gamma_specs(-1.0, 2.0, 10.0, stop_time=20.0)
    dask_store, here_store = RunStore(tmp_path / "dask"), RunStore(tmp_path / "here")
    with local_cluster(2) as cluster:
        report = execute(specs, dask_store, loop_fmus, scheduler=cluster.scheduler_address)
    execute(specs, here_store, loop_fmus, workers=0)
    assert sorted(report.executed) == sorted(s.key for s in specs) and report.failed == [specs[0].key]
    for spec in specs:
        on_dask, here = dask_store.load(spec), here_store.load(spec)
        assert on_dask.status == here.status and on_dask.error == here.error
        assert np.array_equal(on_dask.data, here.data)
        np.testing.assert_equal(on_dask.metrics, here.metrics)  # NaN == NaN here
        assert on_dask.info["worker"].startswith("tcp://") and here.info["worker"] == "in-process"
        assert on_dask.info["fmu_sha256"] == here.info["fmu_sha256"]


def test_interrupt_on_dask_keeps_results_and_closes_the_cluster(loop_fmus, tmp_path, capsys):
    specs = gamma_specs(1.0, 2.0, 3.0, 4.0, stop_time=20.0)
    store = RunStore(tmp_path)
    with pytest.raises(KeyboardInterrupt):
        execute(specs, store, loop_fmus, workers=2, progress=InterruptAfterFirst)
    assert "interrupted:" in capsys.readouterr().err
    stored = [s for s in specs if RunStore(tmp_path).entry(s) is not None]
    assert len(stored) >= 1 and all(store.load(s).ok for s in stored)
    deadline = time.monotonic() + 10
    while _worker_processes() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _worker_processes() == []


def _worker_processes() -> list[psutil.Process]:
    """Child processes other than multiprocessing's resource tracker (which lives on by design)."""
    alive = []
    for p in psutil.Process().children(recursive=True):
        try:
            if "resource_tracker" not in " ".join(p.cmdline()):
                alive.append(p)
        except psutil.Error:  # exited meanwhile
            pass
    return alive


@pytest.mark.parametrize("kwargs,fragment", [
    ({"workers": -1}, "workers = -1 must be 0"),
    ({"scheduler": "localhost:8786"}, "must be an address like tcp://host:8786"),
])
def test_bad_executor_settings_are_refused(loop_fmus, tmp_path, kwargs, fragment):
    with pytest.raises(ExecutionError) as info:
        execute(gamma_specs(1.0), RunStore(tmp_path), loop_fmus, **kwargs)
    assert fragment in str(info.value)


class FakeTerminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_redraws_on_a_terminal_and_writes_rarely_to_a_log(monkeypatch):
    monkeypatch.setattr("cosim.progress.TTY_INTERVAL_S", 0.0)
    tty = FakeTerminal()
    line = RunsProgress(4, stream=tty)
    for status in ("ok", "failed", "diverged", "ok"):
        time.sleep(0.002)  # tqdm redraws only when time has passed
        line.update(status)
    line.close()
    frames = [f for f in tty.getvalue().split("\r") if f]
    assert [f.split(" [")[0] for f in frames[:5]] == [
        "runs: 0/4 done", "runs: 1/4 done", "runs: 2/4 done, 1 failed",
        "runs: 3/4 done, 1 diverged, 1 failed", "runs: 4/4 done, 1 diverged, 1 failed"]
    assert tty.getvalue().endswith("\n")
    log = io.StringIO()  # not a terminal: a line at the start and at the end only
    line = RunsProgress(4, stream=log)
    for _ in range(4):
        line.update("ok")
    line.close()
    assert [f.split(" [")[0] for f in log.getvalue().split("\r") if f] == ["runs: 0/4 done",
                                                                        "runs: 4/4 done"]
