"""`sdmrac paper`: figures, tables and verdicts, with every number traceable to the run files."""
from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from cosim.experiments.metrics import DEFAULT_REFERENCE, METRIC_NAMES, run_metrics
from cosim.experiments.paper import PaperDesign, run_paper
import cosim.cli

pytestmark = pytest.mark.slow  # Dask clusters and whole experiment runs

FIGURES = ("fig1_states.png", "fig2_uncertainty.png", "fig3_weights.png")


@pytest.fixture
def sdmrac():
    """Exit code of ``sdmrac ARGS`` through the CLI's own main (output goes to capsys)."""
    return lambda *args: cosim.cli.main([str(a) for a in args])


def recomputed_table(out) -> dict[tuple[str, str], tuple[int, float, float]]:
    """``{(mode, quantity): (n, mean, std)}`` straight from ``runs/*.npz`` (not via the store)."""
    values: dict[tuple[str, str], list[float]] = {}
    for path in sorted((out / "runs").glob("*.npz")):
        with np.load(path, allow_pickle=False) as f:
            data, meta = f["data"], json.loads(f["meta"].tobytes())
        if meta["status"] != "ok":
            continue
        spec = meta["spec"]
        metrics = run_metrics(data, DEFAULT_REFERENCE, spec["step_size"])
        for name in METRIC_NAMES:
            stored = meta["metrics"][name]
            assert (stored is None and math.isnan(metrics[name])) or stored == metrics[name], name
            values.setdefault((meta["spec"]["mode"], name), []).append(metrics[name])
        values.setdefault((meta["spec"]["mode"], "wall_time_s"), []).append(meta["wall_time_s"])
    return {k: (len(v), float(np.mean(v)), float(np.std(v, ddof=1)) if len(v) > 1 else math.nan)
            for k, v in values.items()}


def assert_table_matches_run_files(out) -> list[dict]:
    with open(out / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    expected = recomputed_table(out)
    assert {(r["mode"], r["quantity"]) for r in rows} == set(expected)
    for r in rows:
        n, mean, std = expected[(r["mode"], r["quantity"])]
        assert int(r["n_ok"]) == n
        for text, value in ((r["mean"], mean), (r["std"], std)):
            if math.isnan(value):
                assert text == ""
            else:
                assert float(text) == pytest.approx(value, rel=1e-12, abs=1e-300), r
    return rows


def test_paper_outputs_from_the_deterministic_modes_in_this_process(fmus, tmp_path):
    design = PaperDesign(seeds=2, stop_time=30.0, modes=("mrac", "baseline"), candidate="mrac",
                         reference="baseline")
    out = tmp_path / "paper"
    outcome = run_paper(design, out, {r: fmus[r] for r in ("plant", "controller")}, workers=0)
    assert len(outcome.report.executed) == 2 and outcome.failures == []  # once each, not per seed
    for name in FIGURES:
        assert (out / name).stat().st_size > 20_000
    rows = assert_table_matches_run_files(out)
    rms = {r["mode"]: float(r["mean"]) for r in rows if r["quantity"] == "rms_e_phi"}
    assert rms["mrac"] < rms["baseline"] / 5  # the oracle basis really adapts
    text = (out / "metrics.md").read_text()
    assert "run once with seed 0" in text and "| rms_e_phi [rad] |" in text
    verdicts = json.loads((out / "verdicts.json").read_text())
    assert [v["status"] for v in verdicts] == ["not evaluable"] * 5  # one run per mode
    assert "needs at least 2 successful runs" in (out / "verdicts.md").read_text()


def test_paper_command_compares_the_deep_modes_on_a_local_cluster(fmus, tmp_path, sdmrac, capsys):
    out = tmp_path / "paper"
    code = sdmrac("paper", "--seeds", "2", "--stop-time", "30", "--workers", "2", "--out", out,
                  "--build-dir", fmus["plant"].parent)
    stdout = capsys.readouterr().out
    index = json.loads((out / "index.json").read_text())
    failed = [f"{r['key']}: {r['error']}" for r in index["runs"] if r["status"] != "ok"]
    if failed:  # e.g. the deep learner does not initialise in this tree
        pytest.fail("paper runs failed: " + "; ".join(failed))
    assert code == 0 and index["counts"] == {"ok": 6, "diverged": 0, "failed": 0, "missing": 0}
    assert all(r["worker"].startswith("tcp://") for r in index["runs"])
    for name in FIGURES:
        assert (out / name).stat().st_size > 20_000
    rows = {(r["mode"], r["quantity"]): r for r in assert_table_matches_run_files(out)}
    assert rows[("sdmrac", "trainings")]["mean"] == rows[("dmrac", "trainings")]["mean"] == "6.0"
    assert float(rows[("sdmrac", "band_active")]["mean"]) > 0  # a real spread of the draws
    assert float(rows[("dmrac", "band_active")]["mean"]) == 0  # deterministic features
    verdicts = json.loads((out / "verdicts.json").read_text())
    assert [v["claim"] for v in verdicts] == ["1", "2a", "2b", "3", "4"]
    assert all(v["status"] in ("holds", "does not hold", "undecided") for v in verdicts)  # all evaluable
    for v in verdicts:  # 2 seeds are too few to refute a claim: what is not significant is undecided
        assert (v["status"] == "undecided") == (v["note"] == "n = 2 seeds; at least 3 needed for 80% power")
        assert f"claim {v['claim']}: {v['status']}" in stdout
        assert all(t["p_less"] is not None and 0 <= t["p_less"] <= 1 for t in v["tests"])
    assert "wrote " in stdout and str(out) in stdout


@pytest.mark.parametrize("args,fragment", [
    (["paper", "--seeds", "0"], "argument --seeds: 0 must be at least 1"),
    (["paper", "--stop-time", "10.005"], "not a positive whole multiple"),
    (["paper", "--workers", "-2"], "must be 0 (run in this process) or more"),
])
def test_paper_user_mistakes_give_one_line_and_exit_code_2(sdmrac, capsys, args, fragment):
    assert sdmrac(*args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and fragment in err[0]
