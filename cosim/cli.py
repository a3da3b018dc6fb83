"""Command-line interface ``sdmrac``.

Exit codes: 0 done; 2 a problem the user can fix (every
:class:`~fmu_common.errors.SdmracError`: unknown names, missing files, invalid
values, a compiler that fails; and operating-system errors such as a folder
that cannot be written), reported in one line on stderr; 1 a simulation that
failed mid-run (the results recorded so far are written and the message says
where it failed), or a software failure: one line, and the traceback with
``sdmrac --debug``; 130 interrupted.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any, NoReturn, Sequence

import numpy as np

from fmu_common.scenarios import SCENARIOS, get_scenario
from fmu_common.errors import SdmracError
from fmu_controller.config import ControllerConfig
from fmu_controller.modes import BASES, MODES
from fmu_plant.plant_behaviour import parameter_problem as plant_parameter_problem

from . import native_loader
from .build import FMI_VERSIONS
from .cli_types import UsageError, add_build_dir_option, built_fmus, parse_value, positive_int
from .experiments.commands import add_commands as add_experiment_commands
from .master import ALGORITHMS, CoSimulation, SimulationError
from .names import CONTROLLER_PARAMETERS, PLANT_PARAMETERS, unknown_names
from .system import MAX_STEP, step_problem

EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line instead of usage + message
        command = self.prog.partition(" ")[2]  # "sdmrac run" -> "run"; main() says "sdmrac: error:"
        raise UsageError(f"{command}: {message}" if command else message)


def parse_assignments(items: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``["controller.Gamma=5", "plant.W0=2"]`` -> ``{"controller": {"Gamma": 5}, "plant": {"W0": 2}}``.

    Names are checked against the FMUs' parameters, with a "did you mean" for a typo.
    """
    known = {"controller": CONTROLLER_PARAMETERS, "plant": PLANT_PARAMETERS}
    out: dict[str, dict[str, Any]] = {"controller": {}, "plant": {}}
    for item in items:
        name, sep, value = item.partition("=")
        inst, dot, var = name.partition(".")
        if not sep or not dot or not var:
            raise UsageError(f"--set {item!r}: expected INSTANCE.VARIABLE=VALUE, e.g. controller.Gamma=5")
        if inst not in out:
            raise UsageError(f"--set {item!r}: unknown instance {inst!r}; expected controller or plant")
        problem = unknown_names(inst, [var], known[inst])
        if problem:
            raise UsageError(f"--set {item!r}: {problem}")
        out[inst][var] = parse_value(value, known[inst][var].type)
    return out


def _check_files(config: ControllerConfig) -> None:
    """Refuse before running: a ``weights_file`` that is not there, or a ``save_weights_file``
    whose folder is not (the network would be lost at the end of the run)."""
    if config.weights_file and not Path(config.weights_file).is_file():
        raise UsageError(f"controller.weights_file {config.weights_file!r}: no such file")
    folder = Path(config.save_weights_file).parent
    if config.save_weights_file and not folder.is_dir():
        raise UsageError(f"controller.save_weights_file {config.save_weights_file!r}: "
                         f"folder {str(folder)!r} does not exist")


def _build(args: argparse.Namespace) -> dict[str, Path]:
    """Every FMU of ``--fmi`` in ``--build-dir`` (:func:`cosim.cli_types.built_fmus`)."""
    return built_fmus(args.build_dir, getattr(args, "fmi", 2), force=getattr(args, "force", False),
                      verbose=args.command == "build")


def cmd_build(args: argparse.Namespace) -> int:
    _build(args)
    why = native_loader.loader_unavailable()
    if why:
        print(f"note: {why}: the FMUs load only in hosts that run Python (fmpy, libcosimpy, ...)")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from benchmarks.bench import format_table, run_bench
    from .results import atomic_write_text, write_json

    _scenario(args.scenario)
    values = parse_assignments(args.set)
    if values["plant"]:  # both paths run the paper's plant: a plant setting would be dropped
        raise UsageError(f"--set plant.{next(iter(values['plant']))}: bench times the nominal "
                         f"wing-rock plant and takes controller settings only")
    controller = {"mode": args.mode, **values["controller"]}
    _check_files(ControllerConfig.from_values(controller))  # report bad values before running anything
    _check_step(args.step)
    if args.compare_to is None:
        if args.commands or args.markdown:
            raise UsageError("--commands and --markdown go with --compare-to REV")
        report = run_bench(_build(args), controller, args.scenario, args.step, args.repeat)
        print(format_table(report))
        print(f"wrote {write_json(args.json, report)}")
        return 0
    from benchmarks.bench_compare import CompareError, compare, format_compare, revision

    if "trainer" in controller:
        raise UsageError("--compare-to times both trainers; leave controller.trainer out")
    try:
        revision(args.compare_to)  # before anything is built
    except CompareError as exc:
        raise UsageError(f"--compare-to {args.compare_to}: {exc}") from None
    fmus = _build(args)
    try:
        report = compare(args.compare_to, fmus, controller, args.scenario, args.step, args.repeat,
                         args.commands, args.command_repeat)
    except CompareError as exc:
        raise UsageError(f"--compare-to {args.compare_to}: {exc}") from None
    text = format_compare(report, "sdmrac " + " ".join(args.argv))
    print(text)
    print(f"wrote {write_json(args.json, report)}")
    if args.markdown:
        atomic_write_text(args.markdown, text)
        print(f"wrote {args.markdown}")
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


#: Defaults of the options that describe the loop (with ``run --ssp`` they come from the file):
#: the controller's own parameter defaults, so ``sdmrac run`` runs what the FMU does by default.
_LOOP_DEFAULTS: dict[str, Any] = {"mode": CONTROLLER_PARAMETERS["mode"].start,
                                  "basis": CONTROLLER_PARAMETERS["basis"].start,
                                  "scenario": "paper", "seed": CONTROLLER_PARAMETERS["seed"].start}
_DEFAULT_STEP = 0.01


def _check_step(step: float) -> None:
    problem = step_problem(step)
    if problem:
        raise UsageError(f"--step {step:g}: {problem}")


def _loop(args: argparse.Namespace) -> tuple[Any, dict[str, Any], dict[str, Any], float, float]:
    """``(scenario, controller, plant, step, stop)`` from the loop options, defaults filled in."""
    for name, value in _LOOP_DEFAULTS.items():
        if getattr(args, name) is None:
            setattr(args, name, value)
    scenario = _scenario(args.scenario)
    values = parse_assignments(args.set)
    controller = {"mode": args.mode, "basis": args.basis, "seed": args.seed, **values["controller"]}
    _check_files(ControllerConfig.from_values(controller))  # report mistakes before building anything
    problem = plant_parameter_problem(values["plant"])
    if problem:
        raise UsageError(f"plant parameter {problem}")
    step = _DEFAULT_STEP if args.step is None else args.step
    _check_step(step)
    stop = scenario.stop_time if args.stop_time is None else args.stop_time
    return scenario, controller, values["plant"], step, stop


def cmd_run(args: argparse.Namespace) -> int:
    from .system import closed_loop, print_problems

    if args.ssp is not None:
        return _run_ssp(args)
    scenario, controller, plant, step, stop = _loop(args)
    out = _output_folder(Path(args.out or f"results/{scenario.name}-{args.mode}"))
    fmus = _build(args)
    sim = closed_loop(fmus, scenario, controller, plant, args.algorithm, echo_log=print_problems)
    return _simulate_and_write(sim, 0.0, stop, step, args.record_every, out,
                               f"{args.mode} {scenario.name}",
                               f"{args.mode} on scenario '{scenario.name}'", {"scenario": scenario.name})


def _output_folder(folder: Path, given: Path | None = None) -> Path:
    """``folder``, created and writable: else a one-line UsageError (naming ``--out given``)
    before anything runs."""
    from .results import folder_problem

    problem = folder_problem(folder)
    if problem:
        raise UsageError(f"--out {given or folder}: {problem}")
    return folder


def _run_ssp(args: argparse.Namespace) -> int:
    """``run --ssp FILE``: the system, parameters and default experiment come from the archive."""
    from .ssp import load_ssp
    from .system import print_problems

    given = [f"--{name}" for name in _LOOP_DEFAULTS if getattr(args, name) is not None]
    if args.set:
        given.append("--set")
    if args.fmi != 2:
        given.append("--fmi")
    if given:
        raise UsageError(f"--ssp cannot be combined with {', '.join(given)}: the SSP's FMUs and "
                         f"parameter bindings define the system (--step and --stop-time may override its "
                         f"default experiment)")
    path = Path(args.ssp)
    out = _output_folder(Path(args.out or f"results/{path.stem}"))
    with tempfile.TemporaryDirectory(prefix="sdmrac-ssp-") as tmp:
        fmus, connections, parameters, experiment = load_ssp(path, tmp)
        step = experiment.step_size if args.step is None else args.step
        stop = experiment.stop_time if args.stop_time is None else args.stop_time
        if step is None or stop is None:
            raise UsageError(f"{path}: the SSP's DefaultExperiment gives no "
                             f"{'step size' if step is None else 'stop time'}; give "
                             f"{'--step' if step is None else '--stop-time'}")
        sim = CoSimulation(fmus, connections, parameters, algorithm=args.algorithm,
                           echo_log=print_problems)
        return _simulate_and_write(sim, experiment.start_time, stop, step, args.record_every, out,
                                   path.stem, f"SSP '{path.name}'", {"ssp": str(path)})


def _simulate_and_write(sim: CoSimulation, start: float, stop: float, step: float,
                        record_every: int, out: Path, label: str, title: str,
                        metadata: dict[str, Any]) -> int:
    """Run ``sim`` with a progress bar; write CSV, metadata and (if it is the loop) the plot.

    If writing into ``out`` fails at the end (the disk filled up, the folder
    went away), the results go to a new temporary folder instead and the
    error says where: a finished run is never lost.
    """
    from .progress import progress_bar

    try:
        with progress_bar(stop - start, label) as bar:
            result = sim.run(stop, step, start_time=start, progress=bar, record_every=record_every,
                             timings=False)
        status = 0
    except SimulationError as exc:
        result = exc.result
        print(f"sdmrac: {'stopped' if exc.interrupted else 'run failed'}: {exc}; "
              f"writing the {len(result.data)} rows recorded so far", file=sys.stderr)
        status = EXIT_INTERRUPTED if exc.interrupted else EXIT_FAILED
    plot_title = f"{title} (h = {step:g} s, {sim.algorithm})" if status == 0 else None
    try:
        written = _write_run(out, result, metadata, plot_title)
    except OSError as exc:
        fallback = Path(tempfile.mkdtemp(prefix="sdmrac-results-"))
        written = _write_run(fallback, result, metadata, plot_title)
        print(f"sdmrac: error: cannot write the results into {out} ({exc.strerror or exc}); they "
              f"are in {fallback}/ instead", file=sys.stderr)
        status = status or EXIT_FAILED
    print("wrote " + ", ".join(str(p) for p in written))
    if status == 0:
        print(run_summary(result.data, title, step, sim.algorithm, result.metadata["wall_time_s"],
                          written))
    return status


def _write_run(out: Path, result: Any, metadata: dict[str, Any], plot_title: str | None) -> list[Path]:
    """``results.csv``, ``metadata.json`` and, with a ``plot_title``, ``run.png`` into ``out``."""
    from .plots import plot_run
    from .results import write_csv, write_json

    written = [write_csv(out / "results.csv", result.data),
               write_json(out / "metadata.json", {**result.metadata, **metadata})]
    if plot_title is not None:
        try:
            written.append(plot_run(result.data, plot_title, out / "run.png"))
        except ValueError as exc:  # a system other than the project's loop: no such columns
            print(f"sdmrac: no plot: {exc}", file=sys.stderr)
    return written


def run_summary(data: np.ndarray, title: str, step: float, algorithm: str, wall_s: float,
                written: Sequence[Path]) -> str:
    """One paragraph on a finished run: tracking error, training rounds, wall time, the output folder.

    ``wall_s`` is the master's ``wall_time_s`` of ``metadata.json``: the
    stepping loop, without loading the FMUs and writing the results.

    ``RMS e_phi = sqrt(mean_k (phi_true,k - phi_m,k)^2)`` [rad] over the recorded rows, the true
    roll angle as in the experiments (:func:`cosim.experiments.metrics.true_state`, ``rms``);
    parts whose columns the system does not record (an SSP of other FMUs) are left out.
    """
    from .experiments.metrics import rms, true_state

    columns = set(data.dtype.names)
    span = data["time"][-1] - data["time"][0]
    parts = [f"{title}: {span:g} s simulated (h = {step:g} s, {algorithm}) in {wall_s:.3g} s wall time"]
    if {"plant.phi", "controller.phi_m"} <= columns:
        e_phi = true_state(data)[0] - data["controller.phi_m"]  # scored as the experiments are
        parts.append(f"RMS e_phi = {rms(e_phi):.4g} rad (max |e_phi| = {np.max(np.abs(e_phi)):.3g} rad)")
    if "controller.train_count" in columns:
        rounds = int(data["controller.train_count"][-1])
        parts.append(f"{rounds} training round{'s' if rounds != 1 else ''}")
    return "; ".join(parts) + (f". Results in {written[0].parent}/ "
                               f"({', '.join(p.name for p in written)}).")


def cmd_export_ssp(args: argparse.Namespace) -> int:
    from .ssp import export_ssp

    scenario, controller, plant, step, stop = _loop(args)
    mode = controller.pop("mode")
    if Path(args.out).is_dir():
        raise UsageError(f"--out {args.out}: is a folder; give the SSP file to write, e.g. "
                         f"{Path(args.out) / 'loop.ssp'}")
    _output_folder(Path(args.out).parent, Path(args.out))
    path = export_ssp(args.out, mode, scenario, controller, plant, _build(args), step, stop_time=stop)
    print(f"wrote {path}")
    return 0


def _scenario(name: str):
    try:
        return get_scenario(name)
    except KeyError as exc:
        raise UsageError(str(exc.args[0])) from None


def _commands(text: str) -> tuple[str, ...]:
    from benchmarks.bench_compare import COMMANDS

    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in COMMANDS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a comma-separated list of "
                                         f"{', '.join(COMMANDS)}")
    return names


def make_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="sdmrac", description="S-DMRAC as FMI co-simulation components")
    parser.add_argument("--debug", action="store_true",
                        help="show the traceback of a software failure (first option only)")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    with_build_dir = add_build_dir_option

    def with_fmi(p: argparse.ArgumentParser) -> None:
        p.add_argument("--fmi", type=int, choices=FMI_VERSIONS, default=2,
                       help="FMI version of the FMUs (default 2; 3 builds NAME-fmi3.fmu)")

    p = sub.add_parser("build", help="build the FMUs (reused while the sources are unchanged)")
    with_build_dir(p, creates=True)
    with_fmi(p)
    p.add_argument("--force", action="store_true", help="rebuild even if up to date")
    p.set_defaults(func=cmd_build)

    p = sub.add_parser("validate", help="check FMUs with fmpy's validation")
    with_build_dir(p)
    with_fmi(p)
    p.add_argument("fmus", nargs="*", help="FMU files (default: the project's FMUs, built if needed)")
    p.set_defaults(func=cmd_validate)

    def with_loop(p: argparse.ArgumentParser) -> None:
        d = _LOOP_DEFAULTS
        p.add_argument("--mode", choices=MODES, help=f"controller mode (default {d['mode']})")
        p.add_argument("--basis", choices=BASES, help=f"basis of mode mrac (default {d['basis']})")
        p.add_argument("--scenario", choices=sorted(SCENARIOS), help=f"default {d['scenario']}")
        p.add_argument("--seed", type=int, help=f"default {d['seed']}")
        p.add_argument("--set", action="append", default=[], metavar="INSTANCE.VAR=VALUE",
                       help="set a parameter, e.g. controller.Gamma=5 or plant.W0=2 (repeatable)")
        p.add_argument("--step", type=float, help=f"communication step [s] in (0, {MAX_STEP:g}] "
                                                  f"(default {_DEFAULT_STEP:g})")
        p.add_argument("--stop-time", type=float, default=None, help="override the scenario's horizon [s]")

    p = sub.add_parser("run", help="co-simulate one scenario with one controller mode, or an SSP file")
    with_build_dir(p)
    with_fmi(p)
    with_loop(p)
    p.add_argument("--ssp", type=Path, default=None, metavar="FILE",
                   help="run this SSP archive instead (its parameter bindings and default experiment; "
                        "--step and --stop-time override the latter)")
    p.add_argument("--algorithm", choices=ALGORITHMS, default="gauss-seidel")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default results/SCENARIO-MODE, or results/SSP-NAME)")
    p.add_argument("--record-every", type=positive_int, default=1, metavar="N",
                   help="record every N-th communication point (and the last; default 1): long runs "
                        "in less memory")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("export-ssp", help="write the loop (all three FMUs) as an SSP 1.0 archive")
    with_build_dir(p)
    with_loop(p)
    p.add_argument("--out", type=Path, required=True, metavar="FILE.ssp", help="archive to write")
    p.set_defaults(func=cmd_export_ssp)
    p = sub.add_parser("bench", help="where the time of one run goes: FMI co-simulation vs the "
                       "same cores in-process, side by side")
    with_build_dir(p)
    p.add_argument("--mode", choices=MODES, default=_LOOP_DEFAULTS["mode"])
    p.add_argument("--scenario", choices=sorted(SCENARIOS), default="paper")
    p.add_argument("--step", type=float, default=_DEFAULT_STEP, help="communication step [s]")
    p.add_argument("--set", action="append", default=[], metavar="controller.VAR=VALUE",
                   help="controller parameter, e.g. controller.trainer=async (repeatable)")
    p.add_argument("--repeat", type=positive_int, default=1, metavar="N",
                   help="run each path N times and report the median run (default 1)")
    p.add_argument("--json", type=Path, default=Path("results/bench.json"),
                   help="where to write the figures (default results/bench.json)")
    p.add_argument("--compare-to", metavar="REV", default=None,
                   help="time the FMUs of git revision REV (built in a temporary worktree) "
                        "against these, both trainers, side by side; --repeat runs of each")
    p.add_argument("--commands", type=_commands, default=(), metavar="paper,compare",
                   help="with --compare-to: also time these sdmrac commands of both revisions")
    p.add_argument("--command-repeat", type=positive_int, default=1, metavar="N",
                   help="with --commands: run each command N times per revision (default 1)")
    p.add_argument("--markdown", type=Path, default=None, metavar="FILE.md",
                   help="with --compare-to: also write the tables to this Markdown file")
    p.set_defaults(func=cmd_bench)

    add_experiment_commands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv[:1]
    try:
        args = make_parser().parse_args(argv)
        args.argv = argv  # the command line, for reports that say how they were made
        return args.func(args)
    except (SdmracError, OSError) as exc:
        print(f"sdmrac: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("sdmrac: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # noqa: BLE001 (a software failure: one line unless --debug)
        if debug:
            raise
        print(f"sdmrac: internal error: {type(exc).__name__}: {exc} (a bug; `sdmrac --debug ...` "
              f"shows the traceback)", file=sys.stderr)
        return EXIT_FAILED


def entry_point() -> NoReturn:
    """The ``sdmrac`` console script."""
    sys.exit(main())


if __name__ == "__main__":  # the subcommands' UsageError is cosim.cli_types', also under -m
    entry_point()
