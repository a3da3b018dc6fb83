"""The ``sdmrac paper``, ``sdmrac compare`` and ``sdmrac sweep`` commands.

:func:`add_commands` registers both on the ``sdmrac`` command line's
subparsers.  User mistakes raise :class:`cosim.cli_types.UsageError` (one line,
exit code 2); if some runs failed the outputs are still written and the exit
code is 1 (runs whose closed loop diverged are results: counted, listed, exit 0); an interrupt keeps the finished runs and propagates to the CLI
(exit code 130), and the same command resumes.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from ..cli_types import UsageError, add_build_dir_option, built_fmus, int_at_least, positive_float, positive_int
from .protocol import GAMMAS, LEARNING_GRID, SEEDS, TUNING_SEEDS, listed

#: The FMU roles an experiment runs.
ROLES = ("plant", "controller")
_workers = int_at_least(0, "0 (run in this process) or more")


def _build(build_dir: Path | None) -> dict[str, Path]:
    """The FMUs an experiment runs, in ``build_dir`` (:func:`cosim.cli_types.built_fmus`)."""
    return built_fmus(build_dir, roles=ROLES)


def _report(failures: list[str], diverged: list[str], total: int, written: list[Path], out: Path,
            executed: int, skipped: int) -> int:
    """Print what was done and written; exit code 1 if any run failed.

    A run whose closed loop diverged is a result (:mod:`.divergence`), counted and listed,
    not a failure.
    """
    print(f"{executed} run(s) executed, {skipped} already done; results in {out}")
    print("wrote " + ", ".join(str(p) for p in written))
    print(f"{total} run(s): {total - len(diverged) - len(failures)} ok, {len(diverged)} diverged, "
          f"{len(failures)} failed")
    for title, lines in (("diverged (a result: the state left the plant model's bound)", diverged),
                         (f"failed (see {out / 'index.json'})", failures)):
        if lines:
            print(f"{len(lines)} run(s) {title}:")
            for line in lines:
                print(f"  {line}")
    return 1 if failures else 0


def _writable(out: Path) -> None:
    """A one-line UsageError before any run if results cannot be written into ``out``."""
    from ..results import folder_problem

    problem = folder_problem(out)
    if problem:
        raise UsageError(f"--out {out}: {problem}")


def cmd_paper(args: argparse.Namespace) -> int:
    from .execute import ExecutionError
    from .paper import PaperDesign, run_paper
    from .spec import SpecError

    try:
        design = PaperDesign(seeds=args.seeds, stop_time=args.stop_time)
    except SpecError as exc:
        raise UsageError(str(exc)) from None
    _writable(args.out)
    fmus = _build(args.build_dir)
    print(f"paper experiment: {len(design.specs())} runs ({design.seeds_note()})")
    try:
        outcome = run_paper(design, args.out, fmus, workers=args.workers, scheduler=args.scheduler)
    except ExecutionError as exc:
        raise UsageError(str(exc)) from None
    for v in outcome.verdicts:
        print(f"claim {v.claim}: {v.status_text} — {v.statement}")
    return _report(outcome.failures, outcome.diverged, len(design.specs()), outcome.written, args.out,
                   len(outcome.report.executed), len(outcome.report.skipped))


def cmd_compare(args: argparse.Namespace) -> int:
    from .compare import CompareDesign, point_text, run_compare
    from .execute import ExecutionError
    from .spec import SpecError

    options = {}
    if args.gammas is not None:
        options["gammas"] = tuple(args.gammas)
    if args.conditions is not None:
        options["conditions"] = tuple(args.conditions)
    if args.learning_rates is not None or args.train_steps is not None:
        options["learning_grid"] = (
            ("learning_rate", tuple(args.learning_rates or LEARNING_GRID["learning_rate"])),
            ("train_steps", tuple(args.train_steps or LEARNING_GRID["train_steps"])))
    try:
        design = CompareDesign(seeds=args.seeds, stop_time=args.stop_time, **options)
    except SpecError as exc:
        raise UsageError(str(exc)) from None
    _writable(args.out)
    fmus = _build(args.build_dir)
    print(f"compare: {len(design.tuning_specs())} tuning runs, then the held-out conditions "
          f"({', '.join(design.conditions)}) and the noisy Gamma sweep")
    try:
        outcome = run_compare(design, args.out, fmus, workers=args.workers, scheduler=args.scheduler)
    except ExecutionError as exc:
        raise UsageError(str(exc)) from None
    for name, sel in outcome.selections.items():
        print(f"tuned {name}: {point_text(sel.point)} ({sel.reason})")
    for cond, verdicts in outcome.verdicts.items():
        print(f"claims in {cond}: " + "; ".join(f"{v.claim} {v.status}" for v in verdicts))
    # a tuning run is executed again in the second phase if the FMUs changed in between
    executed = len(set(outcome.tuning_report.executed) | set(outcome.report.executed))
    code = _report(outcome.failures, outcome.diverged, outcome.n_runs, outcome.written, args.out,
                   executed, outcome.n_runs - executed)
    print(f"{outcome.n_runs} runs in the comparison, wall time {outcome.elapsed_s:.0f} s")
    return code


def _list_of(kind, what: str):
    """An argparse type: a comma-separated list of ``kind`` values."""
    def parse(text: str) -> list:
        items = [t.strip() for t in text.split(",")]
        if not all(items):
            raise argparse.ArgumentTypeError(f"{text!r}: expected a comma-separated list of {what}")
        try:
            return [kind(t) for t in items]
        except (ValueError, argparse.ArgumentTypeError) as exc:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a comma-separated list of {what} "
                                             f"({exc})") from None
    return parse


def cmd_sweep(args: argparse.Namespace) -> int:
    from .execute import ExecutionError
    from .sweep import SweepFileError, load_sweep, run_sweep

    try:
        plan = load_sweep(args.file)
    except SweepFileError as exc:
        raise UsageError(str(exc)) from None
    out = args.out if args.out is not None else Path("results") / f"sweep-{Path(args.file).stem}"
    _writable(out)
    fmus = _build(args.build_dir)
    print(f"sweep {args.file}: {len(plan.specs)} runs")
    try:
        outcome = run_sweep(plan, out, fmus, workers=args.workers, scheduler=args.scheduler)
    except ExecutionError as exc:
        raise UsageError(str(exc)) from None
    return _report(outcome.failures, outcome.diverged, len(plan.specs), outcome.written, out,
                   len(outcome.report.executed), len(outcome.report.skipped))


def _executor_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=_workers, default=2,
                   help="Dask worker processes of the embedded cluster (default 2; 0: run in this process)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="use this existing Dask cluster instead of an embedded one")
    add_build_dir_option(p)


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    """Register ``paper``, ``compare`` and ``sweep`` on the ``sdmrac`` subparsers."""
    p = subparsers.add_parser("paper", help="the paper's comparison over many seeds (S-DMRAC vs "
                                            "DMRAC, MRAC, baseline): figures, tables, verdicts")
    p.add_argument("--seeds", type=positive_int, default=SEEDS,
                   help=f"seeds 0..N-1 of the deep modes (default {SEEDS})")
    p.add_argument("--out", type=Path, default=Path("results") / "paper",
                   help="output folder (default results/paper)")
    p.add_argument("--stop-time", type=positive_float, default=None,
                   help="shorter horizon for a quick check [s] (default: the scenario's 100 s)")
    _executor_options(p)
    p.set_defaults(func=cmd_paper)

    p = subparsers.add_parser("compare", help="every mode tuned by one protocol, then judged on "
                                              "held-out conditions: tables, Pareto figure, claims")
    p.add_argument("--seeds", type=positive_int, default=SEEDS,
                   help=f"evaluation seeds 0..N-1 (default {SEEDS}; the tuning seeds are "
                        f"{', '.join(map(str, TUNING_SEEDS))})")
    p.add_argument("--out", type=Path, default=Path("results") / "compare",
                   help="output folder (default results/compare)")
    p.add_argument("--stop-time", type=positive_float, default=None,
                   help="shorter horizon for a quick check [s] (default: each scenario's)")
    p.add_argument("--gammas", type=_list_of(positive_float, "positive numbers"), default=None,
                   help=f"Gamma grid (default {listed(GAMMAS)})")
    p.add_argument("--learning-rates", type=_list_of(positive_float, "positive numbers"), default=None,
                   help=f"learning_rate grid of the deep modes (default {listed(LEARNING_GRID['learning_rate'])})")
    p.add_argument("--train-steps", type=_list_of(positive_int, "positive integers"), default=None,
                   help=f"train_steps grid of the deep modes (default {listed(LEARNING_GRID['train_steps'])})")
    p.add_argument("--conditions", type=_list_of(str, "condition names"), default=None,
                   help="held-out conditions to judge (default all; must include paper)")
    _executor_options(p)
    p.set_defaults(func=cmd_compare)

    p = subparsers.add_parser("sweep", help="a parameter grid from a TOML file, over seeds")
    p.add_argument("file", help="sweep TOML file")
    p.add_argument("--out", type=Path, default=None, help="output folder (default results/sweep-FILESTEM)")
    _executor_options(p)
    p.set_defaults(func=cmd_sweep)
