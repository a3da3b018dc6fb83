"""``sdmrac bench``: where the time of one closed-loop run goes, each figure against its floor.

Two paths run the same scenario with the same controller settings, each in
a fresh process (so each reports its own peak resident memory):

* ``fmi``: the controller and plant FMUs stepped by the master, the command
  fed by it (:mod:`benchmarks.bench_loop`, a process that imports no FMU package).  Per
  step: ``exchange`` = the master's get/set calls; the controller step
  through FMI = its inputs set, its outputs read (evaluated lazily at the
  first read: the feature forward pass) and its ``doStep`` (adaptation,
  buffer, training); the plant step likewise.
* ``inprocess``: the same cores stepped by a plain loop
  (:func:`cosim.inprocess.run_inprocess`); controller = evaluate + advance.

Every per-step figure is a median over the run's steps (99th percentile
beside it) and is divided by a floor measured in the same process right
after the run (:mod:`benchmarks.bench_floor`): the controller step by the numpy
floor (``N`` feature draws of the network at one state plus the law, in the
network's precision; the float64 one is reported as well), by the C kernel's
``N`` draws alone and (through FMI) by the step of a do-nothing pythonfmu FMU with
the controller's variables and the project's adapter (:mod:`benchmarks.fmu_floor`), a
training round by its FLOP floor (the same matrix products alone, ``batch_size`` rows).
A ratio moves much less with the machine's load than a time does.

A step "with training" is one in which ``train_count`` increased; with the
asynchronous trainer that is the step that swapped the new features in
(the round itself ran in the worker process, whose peak memory is reported
separately).  The real-time factor is simulated seconds per wall second.

With ``repeat = N`` both paths run ``N`` times, alternating; the table
shows the run of median wall time of each path, and the JSON keeps every
run's wall time, so a noisy machine shows as a spread.  Another revision's
FMUs are timed against these by :mod:`benchmarks.bench_compare`.
"""
from __future__ import annotations

import json
import multiprocessing
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from fmu_common.scenarios import get_scenario
from fmu_controller.config import ControllerConfig
from fmu_controller.modes import mode_info

from cosim.system import CONNECTIONS, loop_parameters

from .bench_floor import measure_floors
from .bench_loop import stats_us
from .fmu_floor import null_recipe

#: The project's root: the ``PYTHONPATH`` of the benchmark processes.
ROOT = Path(__file__).resolve().parent.parent
#: Stepping order of the loop (Gauss-Seidel: the plant gets the command of the same instant).
ORDER = ("controller", "plant")


def network_spec(controller: Mapping[str, Any]) -> dict[str, Any] | None:
    """What the floors need to know of the controller's network (``None`` without one)."""
    config = ControllerConfig.from_values(dict(controller))
    if not config.deep:
        return None
    bayesian = mode_info(config.mode).bayesian
    return {"widths": [2, *config.hidden_layers(), config.features], "bayesian": bayesian,
            "draws": config.mc_samples if bayesian else 1, "precision": config.training_precision,
            "batch_size": config.batch_size, "train_steps": config.train_steps,
            "whole_buffer": True}


def loop_spec(fmus: Mapping[str, Path], scenario: str, step: float,
              controller: Mapping[str, Any]) -> dict[str, Any]:
    """The :mod:`benchmarks.bench_loop` run of the loop of ``sdmrac run`` (controller and plant FMU,
    the command from the master, see :func:`cosim.system.closed_loop`) as plain data."""
    sc = get_scenario(scenario)
    parameters = loop_parameters(sc, controller)
    del parameters["command"]
    return {"fmus": {role: str(Path(fmus[role]).resolve()) for role in ORDER},
            "connections": [list(c) for c in CONNECTIONS], "order": list(ORDER),
            "parameters": parameters, "scenario": scenario, "stop_time": sc.stop_time,
            "step_size": step, "network": network_spec(controller),
            "null_fmu": str(null_fmu().resolve())}


def null_fmu() -> Path:
    """This tree's do-nothing controller FMU (:mod:`benchmarks.fmu_floor`), built if needed:
    the same yardstick for every revision timed."""
    from cosim.build import DEFAULT_BUILD_DIR, build_fmu

    return build_fmu(null_recipe(), DEFAULT_BUILD_DIR)[0]


def run_loop(spec: Mapping[str, Any], root: Path = ROOT) -> dict[str, Any]:
    """:mod:`benchmarks.bench_loop` on ``spec`` in a new process whose master comes from ``root``;
    ``RuntimeError`` with its last line of output if it fails."""
    with tempfile.TemporaryDirectory(prefix="sdmrac-bench-") as tmp:
        spec_file, result_file = Path(tmp) / "spec.json", Path(tmp) / "result.json"
        spec_file.write_text(json.dumps(spec))
        env = {**os.environ, "PYTHONPATH": str(root)}
        proc = subprocess.run([sys.executable, "-m", "benchmarks.bench_loop", str(spec_file),
                               str(result_file)], cwd=tmp, env=env, capture_output=True, text=True)
        if proc.returncode != 0 or not result_file.is_file():
            lines = (proc.stderr or proc.stdout or "no output").strip().splitlines()
            raise RuntimeError(f"the benchmark run failed (exit code {proc.returncode}): "
                               f"{lines[-1] if lines else 'no output'}")
        return json.loads(result_file.read_text())


def _inprocess_path(scenario: str, step: float, controller: dict[str, Any]) -> dict:
    from cosim.inprocess import run_inprocess

    sc = get_scenario(scenario)
    data, info = run_inprocess(sc, step, controller)
    t = info["timings"]
    trained = t["trained"]
    return {"wall_s": info["wall_time_s"], "sim_s": sc.stop_time,
            "controller": stats_us(t["controller"][~trained]),
            "training": stats_us(t["controller"][trained]),
            "plant": stats_us(t["plant"]), "train_rounds": int(info["train_count"]),
            "rms_e_phi": float(np.sqrt(np.mean(data["controller.e_phi"] ** 2))),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "children_peak_rss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0,
            "floors": None if network_spec(controller) is None else
            measure_floors(network_spec(controller))}


def _in_subprocess(func, *args) -> dict:
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(1) as pool:
        return pool.apply(func, args)


def median_run(results: list[dict[str, Any]]) -> dict[str, Any]:
    """The run of median wall time (the lower middle one), with every run's wall time and
    the real-time factor added."""
    median = dict(sorted(results, key=lambda r: r["wall_s"])[(len(results) - 1) // 2])
    median["real_time_factor"] = median["sim_s"] / median["wall_s"]
    median["wall_s_all_runs"] = [r["wall_s"] for r in results]
    return median


def run_bench(fmus: dict[str, Path], controller: dict[str, Any], scenario: str = "paper",
              step: float = 0.01, repeat: int = 1) -> dict[str, Any]:
    """Both paths ``repeat`` times, alternating, each run in its own process; the figures
    of each path's median run (see the module docstring)."""
    spec = loop_spec(fmus, scenario, step, controller)
    runs: dict[str, list[dict]] = {"fmi": [], "inprocess": []}
    for _ in range(repeat):
        runs["fmi"].append(run_loop(spec))
        runs["inprocess"].append(_in_subprocess(_inprocess_path, scenario, step, controller))
    report: dict[str, Any] = {"scenario": scenario, "step_size": step, "controller": controller,
                              "repeat": repeat}
    for name, results in runs.items():
        report[name] = median_run(results)
    report["fmi_over_inprocess"] = report["fmi"]["wall_s"] / report["inprocess"]["wall_s"]
    return report


def per_step(d: dict[str, Any], key: str, floor_us: float | None = None) -> str:
    """``median / p99 [us]``, with ``(= r x floor)`` when a floor is given."""
    s = d.get(key)
    if s is None or s["n"] == 0:
        return "-"
    text = f"{s['median_us']:.0f} / {s['p99_us']:.0f}"
    if floor_us:
        text += f" (= {s['median_us'] / floor_us:.2f}x floor)"
    return text


def step_floor_us(d: dict[str, Any], precision: str) -> float | None:
    floors = d.get("floors")
    return None if floors is None else floors["step_us"][precision]


def round_figure(d: dict[str, Any]) -> str:
    """Training rounds: median duration of a step with training [ms], and all the run's rounds
    against the FLOP floor of the same products (the rows each round used)."""
    s, floors = d.get("training"), d.get("floors")
    if s is None or s["n"] == 0:
        return "-"
    text = f"{s['median_us'] / 1e3:.1f}"
    if floors is not None and floors.get("training_s"):
        text += f" (all rounds = {s['total_s'] / floors['training_s']:.2f}x floor)"
    return text


def floor_rows(f: dict[str, Any], i: dict[str, Any]) -> list[tuple[str, str, str]]:
    """The controller step against the floors that are not numpy: the C kernel's ``N`` draws
    alone and the do-nothing controller FMU's step (FMI only)."""
    rows = []
    kernel = [(d.get("floors") or {}).get("kernel_us") for d in (f, i)]
    if any(kernel):
        rows.append(("floor: the C kernel alone, the N draws [us] (controller step = x floor)",
                     *(f"{k:.1f} ({d['controller']['median_us'] / k:.1f}x)" if k else "-"
                       for k, d in zip(kernel, (f, i)))))
    null = f.get("null_fmu_us")
    if null:
        rows.append(("floor: do-nothing pythonfmu FMU, the controller's variables and getters, "
                     "a step [us] (controller step = x floor)",
                     f"{null:.1f} ({f['controller']['median_us'] / null:.1f}x)", "-"))
    return rows


def format_table(report: dict[str, Any]) -> str:
    """The figures of :func:`run_bench` as a Markdown table."""
    f, i = report["fmi"], report["inprocess"]
    config = ControllerConfig.from_values(dict(report["controller"]))
    precision = config.training_precision
    background = config.trainer == "async"
    rows = [
        ("wall time [s]", f"{f['wall_s']:.2f}", f"{i['wall_s']:.2f}"),
        ("real-time factor", f"{f['real_time_factor']:.1f}x", f"{i['real_time_factor']:.1f}x"),
        ("controller step, no training: median / p99 [us]",
         per_step(f, "controller", step_floor_us(f, precision)),
         per_step(i, "controller", step_floor_us(i, precision))),
        ("step with training: median [ms]" + (" (the swap-in)" if background else ""),
         round_figure(f) if not background else per_step(f, "training"),
         round_figure(i) if not background else per_step(i, "training")),
        ("plant step: median / p99 [us]", per_step(f, "plant"), per_step(i, "plant")),
        ("master exchange (all get/set calls): median / p99 [us]", per_step(f, "exchange"), "-"),
        ("training rounds", str(f["train_rounds"]), str(i["train_rounds"])),
        ("peak resident memory [MB]", f"{f['peak_rss_mb']:.0f}", f"{i['peak_rss_mb']:.0f}"),
    ]
    if f.get("floors") is not None:
        rows.append((f"floors: controller step, {precision} / float64 [us]; a round on "
                     f"batch_size rows [ms]; all the run's rounds [s]",
                     *(f"{d['floors']['step_us'][precision]:.0f} / "
                       f"{d['floors']['step_us']['float64']:.0f}; {d['floors']['round_ms']:.1f}; "
                       + (f"{d['floors']['training_s']:.2f}" if d['floors'].get('training_s')
                          else "-") for d in (f, i))))
    rows += floor_rows(f, i)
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
