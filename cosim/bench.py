"""``sdmrac bench``: where the time of one closed-loop run goes, FMI vs in-process.

Both paths run the same scenario with the same controller settings, each in
a fresh subprocess (so each reports its own peak resident memory):

* ``fmi``: the controller and plant FMUs stepped by the master.  Per step:
  ``controller`` = the controller's ``doStep`` (adaptation, buffer, training),
  ``exchange`` = the master's get/set calls, including the controller's lazy
  evaluation of its outputs (the feature forward pass), ``plant`` = the
  plant's ``doStep``.
* ``inprocess``: the same cores stepped by a plain loop
  (:func:`cosim.inprocess.run_inprocess`); ``controller`` = evaluate + advance.

A step "with training" is one in which a training round finished (the
``train_count`` output increased); with the asynchronous trainer that is the
step that swapped the new features in (the round itself ran in the worker
process, whose peak memory is reported separately).  Times are wall-clock;
the real-time factor is simulated seconds per wall second.

With ``repeat = N`` both paths run ``N`` times, alternating; the table shows
the run of median wall time of each path, and the JSON keeps every run's
wall time, so a noisy machine shows as a spread, not as one lucky number.
"""
from __future__ import annotations

import multiprocessing
import resource
from pathlib import Path
from typing import Any

import numpy as np

from fmu_common.scenarios import get_scenario


def _stats(seconds: np.ndarray) -> dict[str, float]:
    if seconds.size == 0:
        return {"n": 0, "median_us": float("nan"), "p99_us": float("nan"), "total_s": 0.0}
    return {"n": int(seconds.size), "median_us": float(np.median(seconds) * 1e6),
            "p99_us": float(np.percentile(seconds, 99) * 1e6), "total_s": float(seconds.sum())}


def _peak_rss_mb(who: int = resource.RUSAGE_SELF) -> float:
    return resource.getrusage(who).ru_maxrss / 1024.0  # Linux: kB


def _memory() -> dict[str, float]:
    """Peak resident memory of this process and of the largest of its ended child processes
    (with ``trainer=async``, the training worker)."""
    return {"peak_rss_mb": _peak_rss_mb(),
            "children_peak_rss_mb": _peak_rss_mb(resource.RUSAGE_CHILDREN)}


def _fmi_path(fmus: dict[str, str], scenario: str, step: float, controller: dict[str, Any]) -> dict:
    from .system import closed_loop

    sc = get_scenario(scenario)
    result = closed_loop({k: Path(v) for k, v in fmus.items()}, sc, controller).run(sc.stop_time, step)
    t = result.timings
    trained = np.diff(result["controller.train_count"]) > 0
    ctrl = t["doStep.controller"]
    return {"wall_s": result.metadata["wall_time_s"], "sim_s": sc.stop_time,
            "controller": _stats(ctrl[~trained]), "controller_training": _stats(ctrl[trained]),
            "exchange": _stats(t["exchange"]), "plant": _stats(t["doStep.plant"]),
            "train_rounds": int(result["controller.train_count"][-1]),
            "train_s": float(ctrl[trained].sum()), **_memory()}


def _inprocess_path(scenario: str, step: float, controller: dict[str, Any]) -> dict:
    from .inprocess import run_inprocess

    sc = get_scenario(scenario)
    _, info = run_inprocess(sc, step, controller)
    t = info["timings"]
    trained = t["trained"]
    return {"wall_s": info["wall_time_s"], "sim_s": sc.stop_time,
            "controller": _stats(t["controller"][~trained]),
            "controller_training": _stats(t["controller"][trained]),
            "plant": _stats(t["plant"]), "train_rounds": int(info["train_count"]),
            "train_s": float(t["controller"][trained].sum()), **_memory()}


def _in_subprocess(func, *args) -> dict:
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(1) as pool:
        return pool.apply(func, args)


def run_bench(fmus: dict[str, Path], controller: dict[str, Any], scenario: str = "paper",
              step: float = 0.01, repeat: int = 1) -> dict[str, Any]:
    """Both paths ``repeat`` times, alternating, each run in its own process; the figures
    of each path's median run (see the module docstring)."""
    paths = {k: str(v) for k, v in fmus.items()}
    runs: dict[str, list[dict]] = {"fmi": [], "inprocess": []}
    for _ in range(repeat):
        runs["fmi"].append(_in_subprocess(_fmi_path, paths, scenario, step, controller))
        runs["inprocess"].append(_in_subprocess(_inprocess_path, scenario, step, controller))
    report: dict[str, Any] = {"scenario": scenario, "step_size": step, "controller": controller,
                              "repeat": repeat}
    for name, results in runs.items():
        median = sorted(results, key=lambda r: r["wall_s"])[(len(results) - 1) // 2]
        median["real_time_factor"] = median["sim_s"] / median["wall_s"]
        median["wall_s_all_runs"] = [r["wall_s"] for r in results]
        report[name] = median
    report["fmi_over_inprocess"] = report["fmi"]["wall_s"] / report["inprocess"]["wall_s"]
    return report


def format_table(report: dict[str, Any]) -> str:
    """The figures of :func:`run_bench` as a Markdown table."""
    f, i = report["fmi"], report["inprocess"]

    def us(d: dict, key: str) -> str:
        return "-" if d.get(key) is None or d[key]["n"] == 0 else f"{d[key]['median_us']:.0f} / {d[key]['p99_us']:.0f}"

    background = report["controller"].get("trainer") == "async"
    rows = [
        ("wall time [s]", f"{f['wall_s']:.2f}", f"{i['wall_s']:.2f}"),
        ("real-time factor", f"{f['real_time_factor']:.1f}x", f"{i['real_time_factor']:.1f}x"),
        ("controller step, no training: median / p99 [us]", us(f, "controller"), us(i, "controller")),
        ("controller step, with training: median / p99 [us]", us(f, "controller_training"),
         us(i, "controller_training")),
        ("plant step: median / p99 [us]", us(f, "plant"), us(i, "plant")),
        ("master exchange incl. output evaluation: median / p99 [us]", us(f, "exchange"), "-"),
        ("training rounds / total training time [s]", *(
            f"{d['train_rounds']} / {'in the worker' if background else format(d['train_s'], '.2f')}"
            for d in (f, i))),
        ("peak resident memory [MB]", f"{f['peak_rss_mb']:.0f}", f"{i['peak_rss_mb']:.0f}"),
    ]
    if background:
        rows.append(("peak resident memory, training worker process [MB]",
                     f"{f['children_peak_rss_mb']:.0f}", f"{i['children_peak_rss_mb']:.0f}"))
    if report.get("repeat", 1) > 1:
        rows.append((f"wall time of all {report['repeat']} runs [s]",
                     " ".join(f"{w:.2f}" for w in f["wall_s_all_runs"]),
                     " ".join(f"{w:.2f}" for w in i["wall_s_all_runs"])))
    lines = ["| figure | FMI co-simulation | in-process loop |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    what = "median runs" if report.get("repeat", 1) > 1 else "one run each"
    lines.append(f"\nFMI / in-process wall time ({what}): {report['fmi_over_inprocess']:.2f}x "
                 f"(scenario {report['scenario']}, h = {report['step_size']:g} s, "
                 f"controller {report['controller']})")
    return "\n".join(lines)
