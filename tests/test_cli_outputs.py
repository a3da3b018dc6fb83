"""Results are never lost to an output path or to memory: checked before a run, kept after it.

* ``--out`` that cannot be written (a path under a regular file, a folder without write
  permission): one line, exit 2, before any FMU is built or stepped, for every command that
  writes results;
* a write that still fails at the end puts the results into a temporary folder and says where;
* a run whose records do not fit in memory is refused up front with the estimate and the
  ``--record-every`` that fits; with it the run records a subsample;
* the summary's wall time is ``metadata.json``'s.
"""
from __future__ import annotations

import errno
import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from cosim import cli, master, results
from cosim.results import read_csv

WRITERS = [  # every command that writes results, with its --out pointing under a regular file
    ["run", "--mode", "mrac", "--stop-time", "1", "--out", "{file}/out"],
    ["run", "--ssp", "loop.ssp", "--out", "{file}/out"],
    ["export-ssp", "--out", "{file}/loop.ssp"],
    ["paper", "--out", "{file}/paper"],
    ["compare", "--out", "{file}/compare"],
    ["sweep", "docs/sweep-example.toml", "--out", "{file}/sweep"],
]


@pytest.fixture
def nothing_may_run(monkeypatch):
    """Building or stepping anything fails the test: a refusal must come first."""
    def ran(*args, **kwargs):
        raise AssertionError("the command built or ran something before refusing")

    monkeypatch.setattr(cli, "_build", ran)
    monkeypatch.setattr("cosim.experiments.commands._build", ran)
    monkeypatch.setattr(master.CoSimulation, "run", ran)


@pytest.mark.parametrize("args", WRITERS, ids=lambda a: a[0] + ("-ssp" if "--ssp" in a else ""))
def test_an_output_path_under_a_regular_file_is_refused_before_anything_runs(
        args, nothing_may_run, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    if "--ssp" in args:
        (tmp_path / "loop.ssp").write_bytes(b"")
        args = [a.replace("loop.ssp", str(tmp_path / "loop.ssp")) for a in args]
    code = cli.main([a.format(file=blocker) for a in args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert err[0].startswith(f"sdmrac: error: --out {blocker}/") and \
        err[0].endswith(f"{blocker} is a file, not a folder"), err
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["a-file"] + (["loop.ssp"] if "--ssp" in args else []))


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into any folder: run as a user to test it")
def test_a_folder_without_write_permission_is_refused(nothing_may_run, tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    assert cli.main(["run", "--out", str(locked / "out")]) == 2
    assert "cannot write into" in capsys.readouterr().err


def test_a_write_that_fails_at_the_end_keeps_the_results_and_says_where(fmus, tmp_path, capsys,
                                                                        monkeypatch):
    out = tmp_path / "out"
    write_csv = results.write_csv

    def disk_full_in_out(path, data):
        if out in path.parents:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        return write_csv(path, data)

    monkeypatch.setattr(results, "write_csv", disk_full_in_out)
    code = cli.main(["run", "--mode", "mrac", "--stop-time", "1", "--build-dir",
                     str(fmus["plant"].parent), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 1 and "Traceback" not in err
    found = re.search(rf"cannot write the results into {out} \(No space left on device\); they are in "
                      r"(\S+)/ instead", err)
    assert found, err
    kept = read_csv(os.path.join(found.group(1), "results.csv"))
    assert len(kept) == 101 and np.all(np.isfinite(kept["plant.phi"]))
    assert json.load(open(os.path.join(found.group(1), "metadata.json")))["stop_time"] == 1.0


def _recorded_columns(fmus, tmp_path) -> int:
    """The values a communication point records (time, command.r and every output), counted in
    the CSV of a short run: the estimate must cover what the run really stores."""
    out = tmp_path / "short"
    assert cli.main(["run", "--mode", "mrac", "--stop-time", "0.05", "--build-dir",
                     str(fmus["plant"].parent), "--out", str(out)]) == 0
    with open(out / "results.csv") as fh:
        return len(fh.readline().split(","))


def test_a_run_too_long_for_memory_is_refused_up_front_with_the_option_that_helps(
        fmus, capsys, monkeypatch, tmp_path):
    columns = _recorded_columns(fmus, tmp_path)
    capsys.readouterr()
    available = 8 * 2 ** 30
    monkeypatch.setattr(master, "available_memory", lambda: available)
    monkeypatch.setattr(master.CoSimulation, "_step", lambda *a, **k: pytest.fail("it stepped"))
    code = cli.main(["run", "--mode", "mrac", "--stop-time", "1e6", "--build-dir",
                     str(fmus["plant"].parent), "--out", str(tmp_path / "long")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    n_steps = 10 ** 8  # h = 0.01 s
    need = lambda every: 8 * master.recorded_rows(n_steps, every) * columns  # noqa: E731 [B]
    every = next(e for e in range(1, 100) if need(e) <= available // 2)
    assert every > 1
    assert err[0] == (f"sdmrac: error: recording {n_steps + 1} communication points of {columns} "
                      f"values needs {need(1) / 2 ** 30:.1f} GiB of memory, more than half of "
                      f"the 8.0 GiB available: record one point in {every} (record_every = "
                      f"{every}, --record-every {every} on the command line: "
                      f"{need(every) / 2 ** 30:.1f} GiB), or shorten the run")
    assert not (tmp_path / "long").exists()


def test_the_memory_estimate_is_the_record_buffer_and_the_smallest_record_every_fits():
    gib = 2 ** 30
    assert master.memory_problem(10 ** 6, 1, 54, 3, 8 * gib) is None  # 0.43 GiB + 0.02 GiB
    for available in (1 * gib, 4 * gib, 16 * gib):
        text = master.memory_problem(10 ** 8, 1, 54, 0, available)
        every = int(re.search(r"record_every = (\d+)", text).group(1))
        need = lambda e: 8 * master.recorded_rows(10 ** 8, e) * 54  # noqa: E731
        assert need(every) <= available // 2 < need(every - 1)
    assert "the time of every call alone does not fit" in master.memory_problem(10 ** 8, 1, 54, 3, gib)
    assert [master.recorded_rows(n, e) for n, e in ((10, 1), (10, 3), (9, 3), (10, 20))] == [11, 5, 4, 2]


def test_the_real_10_to_6_s_mrac_run_is_refused_without_a_traceback(fmus, tmp_path):
    available = master.available_memory()
    if available is None or available // 2 >= 8 * (10 ** 8 + 1) * 54:
        pytest.skip("this machine has the memory to record a 1e6 s run: it would run for hours")
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--mode", "mrac", "--stop-time",
                           "1e6", "--build-dir", str(fmus["plant"].parent), "--out",
                           str(tmp_path / "long")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("sdmrac: error: recording 100000001 "
                                                           "communication points")


def test_record_every_records_a_subsample_and_the_summary_says_the_metadata_wall_time(
        fmus, tmp_path, capsys):
    full, thin = tmp_path / "full", tmp_path / "thin"
    build = ["--build-dir", str(fmus["plant"].parent), "--mode", "mrac", "--stop-time", "2"]
    assert cli.main(["run", *build, "--out", str(full)]) == 0
    assert cli.main(["run", *build, "--out", str(thin), "--record-every", "7"]) == 0
    a, b = read_csv(full / "results.csv"), read_csv(thin / "results.csv")
    keep = sorted({*range(0, 201, 7), 200})
    assert len(b) == len(keep) and np.array_equal(b, a[keep])
    summary = capsys.readouterr().out.strip().splitlines()[-1]
    wall = json.load(open(thin / "metadata.json"))["wall_time_s"]
    assert f" in {wall:.3g} s wall time" in summary, summary
