"""`sdmrac bench`: both paths run, the median run is reported with its floors, the table shows it."""
from __future__ import annotations

import numpy as np
import pytest

from benchmarks.bench import format_table, run_bench
from benchmarks.bench_floor import round_floor, step_floor, training_rows

pytestmark = pytest.mark.slow  # whole benchmark runs


def test_bench_reports_the_median_of_repeated_runs_of_both_paths(fmus):
    controller = {"mode": "dmrac", "train_interval": 10.0}
    report = run_bench(fmus, controller, scenario="regulation", step=0.05, repeat=3)
    assert report["repeat"] == 3
    for path in ("fmi", "inprocess"):
        r = report[path]
        walls = r["wall_s_all_runs"]
        assert len(walls) == 3 and r["wall_s"] == sorted(walls)[1]
        assert r["real_time_factor"] == pytest.approx(30.0 / r["wall_s"])
        assert r["controller"]["n"] + r["training"]["n"] == 600  # 30 s / 0.05 s
        assert r["train_rounds"] == 3  # at t = 10, 20, 30 s
        assert r["training"]["n"] == 3 and r["training"]["total_s"] > 0
        assert r["peak_rss_mb"] > 10
        floors = r["floors"]
        assert 0 < floors["step_us"]["float32"] and 0 < floors["step_us"]["float64"]
        assert floors["round_ms"] > 0
    assert report["fmi"]["exchange"]["n"] == 597  # the points of the steps without training
    assert report["fmi"]["foreign_package_warnings"] == 0  # each FMU ran the code it bundles
    assert report["fmi"]["floors"]["training_s"] > 0  # the 3 rounds' products alone
    assert report["fmi"]["buffer_at_rounds"] == sorted(report["fmi"]["buffer_at_rounds"])
    assert report["fmi_over_inprocess"] == pytest.approx(
        report["fmi"]["wall_s"] / report["inprocess"]["wall_s"])
    table = format_table(report)
    assert "wall time of all 3 runs" in table and "training worker" not in table
    assert f"| wall time [s] | {report['fmi']['wall_s']:.2f} | {report['inprocess']['wall_s']:.2f} |" in table
    assert "x floor)" in table


def test_the_benchmark_process_forgets_the_fmu_packages_the_master_imported():
    import subprocess
    import sys

    code = ("import sys; import benchmarks.bench_loop as b; before = b.forget_fmu_packages(); "
            "print(sorted(set(m.split('.')[0] for m in before)), "
            "[m for m in sys.modules if m.split('.')[0] in b.FMU_PACKAGES])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "['fmu_common'] []"  # the master's import (fmu_common.errors), then none


def test_the_floors_grow_with_the_work_they_stand_for():
    """Bigger networks and more rows cost more; timing noise aside, by wide margins."""
    small = step_floor((2, 10, 10, 4), 2, "float64", repeats=300)
    large = step_floor((2, 200, 400, 10), 20, "float64", repeats=300)
    assert 0 < small < large
    few = round_floor((2, 100, 200, 10), 4, 20, "float32", repeats=50)
    many = round_floor((2, 100, 200, 10), 400, 20, "float32", repeats=50)
    assert 0 < few < many
    assert round_floor((2, 100, 200, 10), 100, 40, repeats=50) == pytest.approx(
        2 * round_floor((2, 100, 200, 10), 100, 20, repeats=50), rel=0.5)
    assert np.isfinite(step_floor((2, 100, 200, 10), 1, "float32", bayesian=False, repeats=100))


def test_a_round_uses_the_whole_buffer_while_it_fits_a_batch():
    assert [training_rows(m, 100, True) for m in (3, 100, 101, 500)] == [3, 100, 100, 100]
    assert training_rows(3, 100, False) == 100  # the rule before the whole buffer


def test_compare_against_a_revision_without_actuator_conditions_times_the_shared_ones(tmp_path):
    """``sdmrac compare`` of this tree runs the older revision's conditions (its ``saturation``
    is ``saturation_off`` here), and only against such a revision."""
    from benchmarks import bench_compare
    from cosim.experiments.conditions import CONDITIONS

    old = tmp_path / "old" / "cosim" / "experiments"
    old.mkdir(parents=True)
    (old / "conditions.py").write_text('Condition("saturation", ...)\n')
    options = bench_compare.command_options("compare", tmp_path / "old")
    assert options["before"] == ()
    flag, names = options["after"]
    assert flag == "--conditions" and set(names.split(",")) <= set(CONDITIONS)
    assert "saturation_off" in names.split(",") and len(names.split(",")) == 8
    (old / "conditions.py").write_text('"saturation_off"\n')
    assert bench_compare.command_options("compare", tmp_path / "old") == {"before": (), "after": ()}
    assert bench_compare.command_options("paper", tmp_path / "old") == {"before": (), "after": ()}


def test_an_older_revisions_loop_connects_only_what_its_fmus_declare(fmus):
    """47cdbf7's controller has no ``delta_a_applied``: its loop leaves that connection out, and
    keeps the command fed by the master."""
    from benchmarks import bench_compare
    from benchmarks.bench import loop_spec

    spec = loop_spec(fmus, "paper", 0.01, {"mode": "mrac"})
    assert bench_compare.declared_connections(spec) == spec  # this tree declares every end
    renamed = {**spec, "connections": [*spec["connections"], ["plant.phi", "controller.nothing"]]}
    kept = bench_compare.declared_connections(renamed)["connections"]
    assert kept == spec["connections"] and ["command.r", "controller.r"] in kept
