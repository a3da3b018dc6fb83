"""`sdmrac bench`: both paths run, the median run is reported, the table shows it."""
from __future__ import annotations

import pytest

from cosim.bench import format_table, run_bench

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
        assert r["controller"]["n"] + r["controller_training"]["n"] == 600  # 30 s / 0.05 s
        assert r["train_rounds"] == 3  # at t = 10, 20, 30 s
        assert r["controller_training"]["n"] == 3 and r["train_s"] > 0
        assert r["peak_rss_mb"] > 10
    assert report["fmi"]["exchange"]["n"] == 601  # one exchange per communication point
    assert report["fmi_over_inprocess"] == pytest.approx(
        report["fmi"]["wall_s"] / report["inprocess"]["wall_s"])
    table = format_table(report)
    assert "wall time of all 3 runs" in table and "training worker" not in table
    assert f"| wall time [s] | {report['fmi']['wall_s']:.2f} | {report['inprocess']['wall_s']:.2f} |" in table
