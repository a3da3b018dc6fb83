"""Every mode against actuators with limits and delays, through the FMUs: diverged or how well it tracks.

One co-simulation per (actuator, contender, seed): the paper scenario, 100 s,
h = 0.01 s, Gauss-Seidel, the plant FMU's own ``delta_a_limit`` /
``delta_a_rate_limit`` / ``delta_a_delay``.  With ``--hedging model`` the
controller is told the same limits and delay (its ``delta_a_limit``,
``delta_a_rate_limit``, ``delta_a_delay``); with ``--hedging measured`` it is
told nothing and hedges with the plant's ``delta_a_applied``; with
``--hedging off`` it is told the limits but does not hedge; ``--hedging none``
sets no controller parameter at all (a controller without hedging).  Prints
a Markdown table: per cell the number of diverged runs and the mean RMS
``e_phi`` against the unhedged reference model [rad] over the others, or the
earliest divergence time (baseline and MRAC run once: the seed changes
nothing for them).  ``--markdown FILE`` also writes the table to ``FILE``, headed by
the command that wrote it (the tables ``docs/hedging.md`` links).

    python benchmarks/actuator_limits.py [--hedging model] [--seeds 1] [--contenders ...]
                                         [--actuators 3.0/20/0,2.75/20/0.02] [--out DIR]
                                         [--set NAME=VALUE ...] [--markdown FILE]

An actuator is written ``LIMIT/RATE/DELAY`` (rad/s^2, rad/s^3, s; 0 = none).
Runs are stored in ``--out`` (default: a temporary folder), so a second call
with the same folder only runs what is missing.
"""
from __future__ import annotations

import argparse
import math
import shlex
import sys
import tempfile
from pathlib import Path

import numpy as np

from cosim.build import DEFAULT_BUILD_DIR, build_all
from cosim.cli_types import setting
from cosim.experiments.execute import execute
from cosim.experiments.spec import make_spec
from cosim.experiments.store import RunStore
from cosim.results import atomic_write_text
from fmu_controller.modes import DETERMINISTIC_MODES

#: The actuators of issue 18's table: (limit [rad/s^2], rate limit [rad/s^3], delay [s]).
ISSUE_ACTUATORS = ((3.5, 20.0, 0.0), (3.0, 20.0, 0.0), (3.0, 15.0, 0.0), (2.75, 20.0, 0.0))
#: name -> (mode, controller overrides)
CONTENDERS = {
    "baseline": ("baseline", {}),
    "mrac_g10": ("mrac", {"Gamma": 10.0}),
    "mrac_g100": ("mrac", {"Gamma": 100.0}),
    "rbf_g30": ("mrac", {"basis": "rbf", "Gamma": 30.0}),
    "rbf_g10": ("mrac", {"basis": "rbf", "Gamma": 10.0}),
    "rbf_g100": ("mrac", {"basis": "rbf", "Gamma": 100.0}),
    "dmrac_g10": ("dmrac", {"Gamma": 10.0}),
    "dmrac_g100": ("dmrac", {"Gamma": 100.0}),
    "sdmrac_g10": ("sdmrac", {"Gamma": 10.0}),
    "sdmrac_g100": ("sdmrac", {"Gamma": 100.0}),
}
ISSUE_CONTENDERS = ("baseline", "mrac_g10", "mrac_g100", "rbf_g30", "dmrac_g10")


def actuator(text: str) -> tuple[float, float, float]:
    parts = text.split("/")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"actuator {text!r} is not LIMIT/RATE/DELAY")
    try:
        values = tuple(float(x) for x in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"actuator {text!r}: not numbers") from None
    return values  # type: ignore[return-value]


def controller_values(hedging: str, limit: float, rate: float, delay: float) -> dict:
    if hedging == "none":
        return {}
    if hedging == "measured":
        return {"hedging": "measured"}
    return {"hedging": hedging, "delta_a_limit": limit, "delta_a_rate_limit": rate,
            "delta_a_delay": delay}


def describe(act: tuple[float, float, float]) -> str:
    limit, rate, delay = act
    parts = [f"{limit:g} rad/s^2" if limit else "no limit", f"{rate:g} rad/s^3" if rate else "no rate limit"]
    if delay:
        parts.append(f"delay {delay:g} s")
    return ", ".join(parts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hedging", default="model", choices=("none", "model", "measured", "off"))
    ap.add_argument("--seeds", default="1", help="comma-separated seeds")
    ap.add_argument("--contenders", default=",".join(ISSUE_CONTENDERS),
                    help=f"comma-separated, of {', '.join(CONTENDERS)}")
    ap.add_argument("--actuators", type=lambda s: [actuator(a) for a in s.split(",")],
                    default=list(ISSUE_ACTUATORS))
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--build-dir", type=Path, default=DEFAULT_BUILD_DIR)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--markdown", type=Path, default=None, help="also write the table to this file")
    ap.add_argument("--set", action="append", type=setting, default=[], metavar="NAME=VALUE",
                    help="controller parameter for every contender (repeatable), e.g. "
                         "learning_rate=0.0003")
    args = ap.parse_args()
    extra = dict(args.set)
    names = args.contenders.split(",")
    unknown = [n for n in names if n not in CONTENDERS]
    if unknown:
        ap.error(f"unknown contender(s) {', '.join(unknown)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    fmus = build_all(args.build_dir)
    cells = {}
    for act in args.actuators:
        limit, rate, delay = act
        plant = {"delta_a_limit": limit, "delta_a_rate_limit": rate, "delta_a_delay": delay}
        for name in names:
            mode, fixed = CONTENDERS[name]
            ctrl = {**fixed, **extra, **controller_values(args.hedging, limit, rate, delay)}
            runs = seeds[:1] if mode in DETERMINISTIC_MODES else seeds  # the seed changes nothing
            cells[act, name] = [make_spec(mode, seed, args.scenario, controller=ctrl, plant=plant)
                                for seed in runs]
    specs = [s for group in cells.values() for s in group]
    with tempfile.TemporaryDirectory(prefix="sdmrac-actuators-") as tmp:
        store = RunStore(args.out or Path(tmp))
        execute(specs, store, fmus, workers=args.workers)
        lines = [f"hedging = {args.hedging}; seeds {seeds}; cell: diverged runs / runs, then mean "
                 f"RMS e_phi against the unhedged reference [rad] of the others (or the earliest "
                 f"divergence)", "",
                 "| actuator | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        for act in args.actuators:
            row = [_cell([store.entry(s) for s in cells[act, name]]) for name in names]
            lines.append(f"| {describe(act)} | " + " | ".join(row) + " |")
    print("\n".join(lines))
    if args.markdown:
        argv = sys.argv[1:]
        if "--out" in argv:  # the run cache's folder says nothing about the table
            del argv[argv.index("--out"):argv.index("--out") + 2]
        command = shlex.join(["python", "benchmarks/actuator_limits.py", *argv])
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.markdown, f"Written by `{command}`.\n\n" + "\n".join(lines) + "\n")
        print(f"wrote {args.markdown}")


def _cell(entries) -> str:
    ok = [e for e in entries if e and e["status"] == "ok"]
    diverged = [e for e in entries if e and e["status"] == "diverged"]
    failed = len(entries) - len(ok) - len(diverged)
    text = f"{len(diverged)}/{len(entries)}"
    if ok:
        metric = "rms_e_phi_ref" if "rms_e_phi_ref" in ok[0]["metrics"] else "rms_e_phi"
        values = [e["metrics"][metric] for e in ok]
        text += f" {np.mean(values):.3f}"
        if len(values) > 1:
            text += f" (max {max(values):.3f})"
    if diverged:
        times = [e.get("divergence", {}).get("time_s", math.nan) for e in diverged]
        text += f" div {min(times):.0f} s"
    if failed:
        text += f" FAILED {failed}"
    return text


if __name__ == "__main__":
    main()
