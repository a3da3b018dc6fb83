"""``sdmrac bench --compare-to REV``: another revision's FMUs and commands timed beside this tree's.

The revision is checked out into a temporary ``git worktree`` and its FMUs
are built there by its own ``sdmrac build``.  Then, alternating the order
from round to round so that a drift in the machine's load hits both alike:

* the closed loop through FMI, once with ``trainer = sync`` and once with
  ``trainer = async``, each run in a fresh process by this tree's master
  (:mod:`benchmarks.bench_loop`, which imports no FMU package, so each revision's
  FMUs run the code they bundle): the per-step parts (exchange, controller
  step, plant step), the training rounds and the wall time, with the floors
  of :mod:`benchmarks.bench_floor` measured in each process;
* optionally whole commands (``paper``, ``compare``), each revision's own
  ``sdmrac`` in its own tree with its own FMUs and default settings.

A run's wall time is the best of the ``repeat`` runs (the least disturbed
by other work on the machine); per-step figures are medians over the steps
of the run with the median wall time.  The tables give both revisions side
by side and the speed-up, ``before / after``.
"""
from __future__ import annotations

import contextlib
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

from cosim.archive import read_model_description

from .bench import ROOT, loop_spec, median_run, run_loop

#: Whole commands that can be timed, with the options each revision's ``sdmrac`` gets.
COMMANDS: dict[str, tuple[str, ...]] = {"paper": ("paper",), "compare": ("compare",)}
#: ``sdmrac compare``'s held-out conditions from before the actuator conditions (an older
#: revision's ``saturation`` is this tree's ``saturation_off``: the controller not told, not
#: hedging).  Against a revision without them this tree's compare runs only these, so both
#: time the same protocol on the same plants.
PRE_ACTUATOR_CONDITIONS = "paper,steps,noise,saturation_off,chowdhary,elzebda,elzebda_tenth,non_wing_rock"
TRAINERS = ("sync", "async")


class CompareError(RuntimeError):
    """The revision cannot be checked out, built or run."""


def git(*args: str, cwd: Path = ROOT) -> str:
    proc = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise CompareError(f"git {' '.join(args)}: {proc.stderr.strip() or proc.stdout.strip()}")
    return proc.stdout.strip()


def describe(tree: Path = ROOT) -> str:
    """``<short hash>`` of ``tree``'s HEAD, with ``+changes`` if its tracked files differ."""
    head = git("rev-parse", "--short", "HEAD", cwd=tree)
    dirty = git("status", "--porcelain", "--untracked-files=no", cwd=tree)
    return head + ("+changes" if dirty else "")


def revision(rev: str) -> str:
    """The commit ``rev`` names in this tree's repository; ``CompareError`` if none."""
    try:
        return git("rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}")
    except CompareError:
        raise CompareError(f"no commit {rev!r} in the repository of {ROOT}") from None


@contextlib.contextmanager
def checkout(rev: str, folder: Path) -> Iterator[Path]:
    """A detached worktree of ``rev`` in ``folder``, removed afterwards."""
    revision(rev)
    tree = folder / "tree"
    git("worktree", "add", "--detach", str(tree), rev)
    try:
        yield tree
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT,
                       capture_output=True)
        subprocess.run(["git", "worktree", "prune"], cwd=ROOT, capture_output=True)


def _sdmrac(tree: Path, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """``sdmrac ARGS`` of the project in ``tree`` (its own sources first on ``sys.path``)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], cwd=cwd or tree, env=env,
                          capture_output=True, text=True)


def build(tree: Path, build_dir: Path) -> dict[str, Path]:
    """The FMUs of the project in ``tree``, built by its own ``sdmrac build``."""
    proc = _sdmrac(tree, "build", "--build-dir", str(build_dir))
    if proc.returncode != 0:
        raise CompareError(f"building the FMUs of {tree} failed: "
                           f"{(proc.stderr or proc.stdout).strip().splitlines()[-1:]}")
    names = {"plant": "WingRockPlant.fmu", "controller": "SDMRACController.fmu",
             "command": "ScenarioCommand.fmu"}
    fmus = {role: build_dir / name for role, name in names.items()}
    missing = [str(p) for p in fmus.values() if not p.is_file()]
    if missing:
        raise CompareError(f"the build of {tree} made no {', '.join(missing)}")
    return fmus


def time_command(tree: Path, build_dir: Path, command: str, out: Path,
                 extra: tuple[str, ...] = ()) -> tuple[float, int | None]:
    """Wall time [s] of ``sdmrac COMMAND --out OUT --build-dir BUILD_DIR [EXTRA]`` in ``tree``,
    and the number of runs it reports (``None`` if it prints none)."""
    started = time.perf_counter()
    proc = _sdmrac(tree, *COMMANDS[command], "--out", str(out), "--build-dir", str(build_dir),
                   *extra)
    wall = time.perf_counter() - started
    if proc.returncode != 0:
        raise CompareError(f"sdmrac {command} of {tree} failed: "
                           f"{(proc.stderr or proc.stdout).strip().splitlines()[-1:]}")
    found = re.search(r"^(\d+) runs in the comparison|^(\d+) run\(s\): ", proc.stdout, re.M)
    return wall, (int(found.group(1) or found.group(2)) if found else None)


def command_options(command: str, before_tree: Path) -> dict[str, tuple[str, ...]]:
    """Extra options per side: this tree's ``compare`` on :data:`PRE_ACTUATOR_CONDITIONS` when
    the other revision has no actuator conditions."""
    conditions = before_tree / "cosim" / "experiments" / "conditions.py"
    if command == "compare" and "saturation_off" not in conditions.read_text():
        return {"before": (), "after": ("--conditions", PRE_ACTUATOR_CONDITIONS)}
    return {"before": (), "after": ()}


def declared_connections(spec: dict[str, Any]) -> dict[str, Any]:
    """``spec`` with only the connections whose both ends the FMUs of ``spec`` declare: an older
    revision's FMUs lack variables this tree connects (``delta_a_applied`` before hedging), and
    its own loop did not connect them."""
    names = {role: {v.name for v in read_model_description(path).modelVariables}
             for role, path in spec["fmus"].items()}

    def declared(end: str) -> bool:
        role, _, variable = end.partition(".")
        return role not in names or variable in names[role]  # e.g. command.r, fed by the master

    return {**spec, "connections": [c for c in spec["connections"] if all(map(declared, c))]}


def _orders(repeat: int) -> Iterator[tuple[int, tuple[str, str]]]:
    for r in range(repeat):
        yield r, (("before", "after") if r % 2 == 0 else ("after", "before"))


def compare(rev: str, fmus: Mapping[str, Path], controller: Mapping[str, Any],
            scenario: str = "paper", step: float = 0.01, repeat: int = 3,
            commands: Sequence[str] = (), command_repeat: int = 1,
            progress=print) -> dict[str, Any]:
    """Time ``rev`` ("before") against this tree with ``fmus`` ("after"); see the module
    docstring.  ``controller`` holds the settings besides ``trainer``."""
    unknown = sorted(set(commands) - set(COMMANDS))
    if unknown:
        raise CompareError(f"unknown command(s) {', '.join(unknown)}; known: {', '.join(COMMANDS)}")
    report: dict[str, Any] = {
        "before": {"revision": git("rev-parse", "--short", rev)}, "after": {"revision": describe()},
        "scenario": scenario, "step_size": step, "controller": dict(controller), "repeat": repeat,
        "machine": {"cpu": _cpu(), "cores": os.cpu_count(), "python": platform.python_version(),
                    "load_before": os.getloadavg()}}
    with tempfile.TemporaryDirectory(prefix="sdmrac-compare-") as tmp_name:
        tmp = Path(tmp_name)
        with checkout(rev, tmp) as tree:
            trees = {"before": tree, "after": ROOT}
            progress(f"building the FMUs of {report['before']['revision']} in a worktree")
            built = {"before": build(tree, tmp / "fmus-before"), "after": dict(fmus)}
            build_dirs = {"before": tmp / "fmus-before", "after": Path(fmus["controller"]).parent}
            runs: dict[str, dict[str, list]] = {side: {t: [] for t in TRAINERS}
                                                for side in ("before", "after")}
            for r, order in _orders(repeat):
                for trainer in TRAINERS:
                    for side in order:
                        spec = loop_spec(built[side], scenario, step,
                                         {**controller, "trainer": trainer})
                        if side == "before":
                            spec = declared_connections(spec)
                            if spec["network"] is not None:
                                spec["network"]["whole_buffer"] = None  # its minibatch rule unknown
                        progress(f"run {r + 1}/{repeat}, trainer {trainer}: {side}")
                        runs[side][trainer].append(run_loop(spec))
            for side in runs:
                report[side]["loop"] = {t: median_run(rs) for t, rs in runs[side].items()}
                for t, rs in runs[side].items():
                    report[side]["loop"][t]["best_wall_s"] = min(r["wall_s"] for r in rs)
            for command in commands:
                walls: dict[str, list[float]] = {"before": [], "after": []}
                counts: dict[str, int | None] = {}
                extra = command_options(command, tree)
                for r, order in _orders(command_repeat):
                    for side in order:
                        progress(f"sdmrac {command}, run {r + 1}/{command_repeat}: {side}")
                        out = tmp / f"{command}-{side}-{r}"
                        wall, counts[side] = time_command(trees[side], build_dirs[side], command,
                                                          out, extra[side])
                        walls[side].append(wall)
                        shutil.rmtree(out, ignore_errors=True)
                for side in walls:
                    report[side].setdefault("commands", {})[command] = walls[side]
                    report[side].setdefault("command_runs", {})[command] = counts[side]
                    report[side].setdefault("command_options", {})[command] = list(extra[side])
    report["machine"]["load_after"] = os.getloadavg()
    return report


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _speedup(before: float, after: float) -> str:
    return f"{before / after:.2f}x" if after > 0 else "-"


def format_compare(report: dict[str, Any], command_line: str = "") -> str:
    """The report of :func:`compare` as Markdown: one table of parts, one of whole runs."""
    b, a = report["before"], report["after"]
    rev_b, rev_a = b["revision"], a["revision"]
    lines = []
    if command_line:
        lines += [f"Written by `{command_line}`.", ""]
    m = report["machine"]
    lines += [f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}; load average "
              f"{m['load_before'][0]:.1f} before, {m['load_after'][0]:.1f} after. Scenario "
              f"{report['scenario']}, h = {report['step_size']:g} s, controller "
              f"{report['controller'] or 'defaults'}; {report['repeat']} runs of each revision "
              f"and trainer, alternating.", ""]
    lines += [f"| part (per step: median over the steps of the median run) | {rev_b} | {rev_a} "
              f"| speed-up |", "|---|---|---|---|"]

    def part(label: str, key: str, trainer: str = "sync", scale: float = 1.0,
             unit: str = "us") -> None:
        sb, sa = b["loop"][trainer].get(key), a["loop"][trainer].get(key)
        if not sb or not sa or not sb["n"] or not sa["n"]:
            return
        vb, va = sb["median_us"] * scale, sa["median_us"] * scale
        lines.append(f"| {label} [{unit}] | {vb:.1f} | {va:.1f} | {_speedup(vb, va)} |")

    part("master exchange: every get/set call", "exchange")
    part("controller step through FMI: inputs set, doStep, outputs read", "controller")
    part("plant step through FMI", "plant")
    part("training round: a step with training, sync", "training", scale=1e-3, unit="ms")
    for label, key in (("numpy floor of a controller step, float32", "float32"),
                       ("numpy floor of a controller step, float64", "float64")):
        fb, fa = (s["loop"]["sync"].get("floors") for s in (b, a))
        if fb and fa:
            lines.append(f"| {label} (measured in each run) [us] | {fb['step_us'][key]:.1f} | "
                         f"{fa['step_us'][key]:.1f} | - |")
    fb, fa = (s["loop"]["sync"].get("floors") for s in (b, a))
    if fb and fa:
        lines.append(f"| FLOP floor of a training round, batch rows (measured in each run) [ms] | "
                     f"{fb['round_ms']:.1f} | {fa['round_ms']:.1f} | - |")
        cb, ca = (s["loop"]["sync"]["controller"]["median_us"] for s in (b, a))
        key = "float32"
        lines.append(f"| controller step / its run's float32 floor | {cb / fb['step_us'][key]:.2f}x "
                     f"| {ca / fa['step_us'][key]:.2f}x | - |")
        if fb.get("kernel_us") and fa.get("kernel_us"):
            lines.append(f"| C kernel alone, the N draws (this tree's, measured in each run) [us] "
                         f"| {fb['kernel_us']:.1f} | {fa['kernel_us']:.1f} | - |")
    nb, na = (s["loop"]["sync"].get("null_fmu_us") for s in (b, a))
    if nb and na:
        cb, ca = (s["loop"]["sync"]["controller"]["median_us"] for s in (b, a))
        lines.append(f"| do-nothing controller FMU (this tree's variables and adapter), a step "
                     f"(measured in each run) [us] | {nb:.1f} | {na:.1f} | - |")
        lines.append(f"| controller step / the do-nothing FMU's | {cb / nb:.2f}x | {ca / na:.2f}x "
                     f"| - |")
    lines += ["", f"| whole run [s] | {rev_b} | {rev_a} | speed-up |", "|---|---|---|---|"]
    for trainer in TRAINERS:
        lb, la = b["loop"][trainer], a["loop"][trainer]
        lines.append(f"| 100 s co-simulation through FMI, trainer = {trainer}: best of "
                     f"{report['repeat']} (all runs) | {lb['best_wall_s']:.2f} "
                     f"({', '.join(f'{w:.2f}' for w in lb['wall_s_all_runs'])}) | "
                     f"{la['best_wall_s']:.2f} ({', '.join(f'{w:.2f}' for w in la['wall_s_all_runs'])}) "
                     f"| {_speedup(lb['best_wall_s'], la['best_wall_s'])} |")
    for command in b.get("commands", {}):
        wb, wa = b["commands"][command], a["commands"][command]
        nb, na = (s.get("command_runs", {}).get(command) for s in (b, a))
        options = " ".join(a.get("command_options", {}).get(command, []))
        label = f"`sdmrac {command}`" + (f" (`{options}` for {rev_a})" if options else "")
        runs = f", {nb} / {na} runs" if nb and na else ""
        lines.append(f"| {label}: best of {len(wb)} (all runs){runs} | {min(wb):.1f} "
                     f"({', '.join(f'{w:.1f}' for w in wb)}) | {min(wa):.1f} "
                     f"({', '.join(f'{w:.1f}' for w in wa)}) | {_speedup(min(wb), min(wa))} |")
    lines += ["", f"Training rounds: {rev_b} {b['loop']['sync']['train_rounds']} (sync) / "
              f"{b['loop']['async']['train_rounds']} (async), {rev_a} "
              f"{a['loop']['sync']['train_rounds']} / {a['loop']['async']['train_rounds']}. "
              f"RMS e_phi of the median runs: {rev_b} {b['loop']['sync']['rms_e_phi']:.4f} (sync) / "
              f"{b['loop']['async']['rms_e_phi']:.4f} (async), {rev_a} "
              f"{a['loop']['sync']['rms_e_phi']:.4f} / {a['loop']['async']['rms_e_phi']:.4f} rad."]
    return "\n".join(lines) + "\n"
