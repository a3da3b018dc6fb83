"""Command-line interface ``sdmrac``.

User mistakes (unknown names, missing files, invalid values) end with one
line on stderr and exit code 2; a simulation that fails mid-run writes the
results recorded so far, says where it failed, and exits with code 1.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Sequence

from fmu_common.scenarios import SCENARIOS, get_scenario
from fmu_controller.config import BASES, MODES, ConfigError, ControllerConfig

from .archive import ArchiveError
from .build import DEFAULT_BUILD_DIR, RECIPES, build_fmu
from .master import ALGORITHMS, MasterError, SimulationError

EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class UsageError(Exception):
    """A user mistake: reported in one line with exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line instead of usage + message
        raise UsageError(f"{self.prog}: {message}")


def _parse_value(text: str) -> Any:
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def parse_assignments(items: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``["controller.Gamma=5", "plant.W0=2"]`` -> ``{"controller": {"Gamma": 5}, "plant": {"W0": 2}}``."""
    out: dict[str, dict[str, Any]] = {"controller": {}, "plant": {}}
    for item in items:
        name, sep, value = item.partition("=")
        inst, dot, var = name.partition(".")
        if not sep or not dot or not var:
            raise UsageError(f"--set {item!r}: expected INSTANCE.VARIABLE=VALUE, e.g. controller.Gamma=5")
        if inst not in out:
            raise UsageError(f"--set {item!r}: unknown instance {inst!r}; expected controller or plant")
        out[inst][var] = _parse_value(value)
    return out


def _build(args: argparse.Namespace) -> dict[str, Path]:
    paths = {}
    for role, recipe in RECIPES.items():
        path, rebuilt = build_fmu(recipe, args.build_dir, force=getattr(args, "force", False))
        if getattr(args, "verbose_build", False):
            print(f"{'built ' if rebuilt else 'up to date'} {path}")
        paths[role] = path
    return paths


def cmd_build(args: argparse.Namespace) -> int:
    args.verbose_build = True
    _build(args)
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    from fmpy.validation import validate_fmu

    paths = [Path(p) for p in args.fmus] if args.fmus else list(_build(args).values())
    failed = 0
    for path in paths:
        if not path.is_file():
            raise UsageError(f"FMU not found: {path}")
        problems = validate_fmu(str(path))
        if problems:
            failed += 1
            print(f"{path}: {len(problems)} problem(s)")
            for p in problems:
                print(f"  {p}")
        else:
            print(f"{path}: no problems")
    return EXIT_FAILED if failed else 0


def cmd_run(args: argparse.Namespace) -> int:
    from .plots import plot_run
    from .progress import progress_bar
    from .results import write_csv, write_json
    from .system import closed_loop, print_problems

    scenario = _scenario(args.scenario)
    values = parse_assignments(args.set)
    controller = {"mode": args.mode, "basis": args.basis, "seed": args.seed, **values["controller"]}
    ControllerConfig.from_values(controller)  # report bad values before building anything
    fmus = _build(args)
    out = Path(args.out or f"results/{scenario.name}-{args.mode}")
    sim = closed_loop(fmus, scenario, controller, values["plant"], args.algorithm,
                      echo_log=print_problems)
    stop = scenario.stop_time if args.stop_time is None else args.stop_time
    try:
        with progress_bar(stop, f"{args.mode} {scenario.name}") as bar:
            result = sim.run(stop, args.step, progress=bar)
        status = 0
    except SimulationError as exc:
        result = exc.result
        print(f"sdmrac: {'stopped' if exc.interrupted else 'run failed'}: {exc}; "
              f"writing the {len(result.data)} rows recorded so far", file=sys.stderr)
        status = EXIT_INTERRUPTED if exc.interrupted else EXIT_FAILED
    written = [write_csv(out / "results.csv", result.data),
               write_json(out / "metadata.json", {**result.metadata, "scenario": scenario.name})]
    if status == 0:
        written.append(plot_run(result.data, f"{args.mode} on scenario '{scenario.name}' "
                                f"(h = {args.step:g} s, {args.algorithm})", out / "run.png"))
    print("wrote " + ", ".join(str(p) for p in written))
    return status


def _scenario(name: str):
    try:
        return get_scenario(name)
    except KeyError as exc:
        raise UsageError(str(exc.args[0])) from None


def make_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="sdmrac", description="S-DMRAC as FMI co-simulation components")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def with_build_dir(p: argparse.ArgumentParser) -> None:
        p.add_argument("--build-dir", type=Path, default=DEFAULT_BUILD_DIR,
                       help=f"folder of the built FMUs (default {DEFAULT_BUILD_DIR})")

    p = sub.add_parser("build", help="build the FMUs (reused while the sources are unchanged)")
    with_build_dir(p)
    p.add_argument("--force", action="store_true", help="rebuild even if up to date")
    p.set_defaults(func=cmd_build)

    p = sub.add_parser("validate", help="check FMUs with fmpy's validation")
    with_build_dir(p)
    p.add_argument("fmus", nargs="*", help="FMU files (default: the project's FMUs, built if needed)")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("run", help="co-simulate one scenario with one controller mode")
    with_build_dir(p)
    p.add_argument("--mode", choices=MODES, default="mrac")
    p.add_argument("--basis", choices=BASES, default="wing_rock", help="basis of mode mrac")
    p.add_argument("--scenario", choices=sorted(SCENARIOS), default="paper")
    p.add_argument("--step", type=float, default=0.01, help="communication step [s]")
    p.add_argument("--stop-time", type=float, default=None, help="override the scenario's horizon [s]")
    p.add_argument("--algorithm", choices=ALGORITHMS, default="gauss-seidel")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="INSTANCE.VAR=VALUE",
                   help="set a parameter, e.g. controller.Gamma=5 or plant.W0=2 (repeatable)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default results/SCENARIO-MODE)")
    p.set_defaults(func=cmd_run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = make_parser().parse_args(argv)
        return args.func(args)
    except (UsageError, MasterError, ConfigError, ArchiveError, FileNotFoundError) as exc:
        print(f"sdmrac: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("sdmrac: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
