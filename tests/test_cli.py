"""The sdmrac command line: one-line errors with exit code 2, and real output files."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from cosim.names import CHOICES
from cosim.results import read_csv


def sdmrac(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=600)


@pytest.mark.parametrize("args,fragment", [
    (["run", "--mode", "foo"], "invalid choice: 'foo'"),
    (["run", "--scenario", "nope"], "invalid choice: 'nope'"),
    (["run", "--set", "controller.Gamma=-3"], "Gamma = -3 is out of range"),
    (["run", "--set", "controller.Gama=3"], "unknown controller parameter(s): Gama (did you mean 'Gamma'?)"),
    (["run", "--set", "plant.w9=3"], "unknown plant parameter(s): w9"),
    (["run", "--set", "controller.weights_file=missing.pt"], "weights_file 'missing.pt': no such file"),
    (["run", "--set", "controller.save_weights_file=no/such/dir/net.pt"], "folder 'no/such/dir' does not exist"),
    (["run", "--step", "50"], "--step 50: the communication step must be in (0, 10] s"),
    (["export-ssp", "--step", "0", "--out", "x.ssp"], "--step 0: the communication step must be in (0, 10] s"),
    (["run", "--build-dir", "no-such-dir"], "--build-dir no-such-dir does not exist"),
    (["validate", "--build-dir", "no-such-dir"], "--build-dir no-such-dir does not exist"),
    (["paper", "--build-dir", "no-such-dir"], "--build-dir no-such-dir does not exist"),
    (["run", "--set", "ctrl.Gamma=3"], "unknown instance 'ctrl'"),
    (["run", "--set", "plant.sensor_noise_phi=-1"], "sensor_noise_phi = -1 is out of range; valid range [0, 1]"),
    (["run", "--set", "controller.train_steps=abc"], "train_steps = 'abc' is not an integer"),
    (["run", "--set", "plant.W0=abc"], "W0 = 'abc' is not a number"),
    (["validate", "missing.fmu"], "FMU not found: missing.fmu"),
    (["build", "--fmi", "4"], "invalid choice: 4"),
    (["run", "--ssp", "loop.ssp", "--fmi", "3"], "--ssp cannot be combined with --fmi"),
    (["frobnicate"], "invalid choice: 'frobnicate'"),
    (["bench", "--set", "plant.W0=abc"], "bench times the nominal wing-rock plant and takes controller settings only"),
    (["bench", "--set", "controller.Gamma=abc"], "Gamma = 'abc' is not a number"),
    (["run", "--seed", "-1"], "seed = -1 is out of range; valid range [0, 2147483647]"),
    (["run", "--record-every", "0"], "run: argument --record-every"),
    (["bench", "--compare-to", "no-such-revision"], "--compare-to no-such-revision: no commit"),
    (["bench", "--compare-to", "HEAD", "--set", "controller.trainer=async"],
     "--compare-to times both trainers"),
    (["bench", "--commands", "paper,frobnicate"], "expected a comma-separated list of paper, compare"),
    (["bench", "--markdown", "out.md"], "--commands and --markdown go with --compare-to REV"),
])
def test_user_mistakes_give_one_line_and_exit_code_2(args, fragment, tmp_path):
    proc = sdmrac(*args, cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0] and "Traceback" not in proc.stderr
    assert lines[0].startswith("sdmrac: error: ") and not lines[0].startswith("sdmrac: error: sdmrac")
    assert proc.stdout == "" and list(tmp_path.iterdir()) == []  # refused before building or writing


def test_did_you_mean_ignores_case_and_stays_quiet_for_nonsense():
    from cosim.names import CONTROLLER_PARAMETERS, did_you_mean

    assert did_you_mean("gamma", CONTROLLER_PARAMETERS) == " (did you mean 'Gamma'?)"
    assert did_you_mean("hidden_size", CONTROLLER_PARAMETERS) == " (did you mean 'hidden_sizes'?)"
    assert did_you_mean("xyzzy", CONTROLLER_PARAMETERS) == ""


def test_build_creates_a_missing_build_dir(tmp_path):
    build = tmp_path / "new" / "fmus"
    proc = sdmrac("build", "--build-dir", str(build))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("built ") == 3 and len(list(build.glob("*.fmu"))) == 3


def test_the_loop_accepts_steps_up_to_the_fmus_limit_and_no_further(fmus):
    from cosim.master import SimulationError
    from cosim.system import MAX_STEP, closed_loop, step_problem
    from fmu_common.scenarios import get_scenario

    at_rest = {"phi0": 0.0, "p0": 0.0, **{f"W{i}": 0.0 for i in range(6)}}  # stays at 0 for any h
    loop = closed_loop(fmus, get_scenario("regulation"), {"mode": "baseline"}, at_rest)
    assert step_problem(MAX_STEP) is None and len(loop.run(MAX_STEP, MAX_STEP).data) == 2
    too_long = 1.5 * MAX_STEP
    assert step_problem(too_long) is not None
    with pytest.raises(SimulationError, match="communication step size"):
        loop.run(too_long, too_long)


@pytest.mark.slow
def test_run_defaults_to_the_fmus_default_mode_and_prints_a_summary(fmus, tmp_path):
    from fmpy import read_model_description

    md = read_model_description(str(fmus["controller"]))
    fmu_default = CHOICES["mode"].name_of(int(next(v.start for v in md.modelVariables if v.name == "mode")))
    out = tmp_path / "run"
    proc = sdmrac("run", "--stop-time", "10", "--build-dir", str(fmus["plant"].parent), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert f'"mode": "{fmu_default}"' in (out / "metadata.json").read_text() and fmu_default == "sdmrac"
    data = read_csv(out / "results.csv")
    e_phi = data["plant.phi"] - data["controller.phi_m"]
    summary = proc.stdout.strip().splitlines()[-1]
    assert f"RMS e_phi = {np.sqrt(np.mean(e_phi ** 2)):.4g} rad" in summary
    assert f"{int(data['controller.train_count'][-1])} training rounds" in summary
    assert "wall time" in summary and str(out) in summary


def test_run_writes_csv_metadata_and_plot(fmus, tmp_path):
    build = fmus["plant"].parent
    out = tmp_path / "run"
    proc = sdmrac("run", "--mode", "mrac", "--stop-time", "5", "--build-dir", str(build),
                  "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    data = read_csv(out / "results.csv")
    assert len(data) == 501 and data["time"][-1] == pytest.approx(5.0)
    assert {"plant.phi", "controller.delta_a", "controller.W_1", "command.r"} <= set(data.dtype.names)
    assert np.all(np.isfinite(data["plant.phi"]))
    assert (out / "run.png").stat().st_size > 10_000
    assert '"algorithm": "gauss-seidel"' in (out / "metadata.json").read_text()


@pytest.mark.slow
def test_run_sets_the_plant_conditions(fmus, tmp_path):
    out = tmp_path / "noisy"
    proc = sdmrac("run", "--mode", "mrac", "--stop-time", "5", "--build-dir", str(fmus["plant"].parent),
                  "--set", "plant.sensor_noise_phi=0.01", "--set", "plant.seed=4",
                  "--set", "plant.delta_a_limit=1.5", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    data = read_csv(out / "results.csv")
    noise = data["plant.phi"] - data["plant.phi_true"]
    assert 0.008 < noise.std() < 0.012 and np.array_equal(data["plant.p"], data["plant.p_true"])
    assert np.abs(data["plant.delta_a_applied"]).max() == 1.5 < np.abs(data["controller.delta_a"]).max()


def test_validate_passes_on_the_built_fmus(fmus):
    proc = sdmrac("validate", str(fmus["plant"]), str(fmus["controller"]))
    assert proc.returncode == 0 and proc.stdout.count("no problems") == 2


def test_build_and_validate_the_fmi3_fmus(fmus3):
    build = str(fmus3["plant"].parent)
    proc = sdmrac("build", "--fmi", "3", "--build-dir", build)
    assert proc.returncode == 0 and proc.stdout.count("-fmi3.fmu") == proc.stdout.count("up to date") == 3
    proc = sdmrac("validate", "--fmi", "3", "--build-dir", build)
    assert proc.returncode == 0 and proc.stdout.count("-fmi3.fmu: no problems") == 3


def test_failed_run_writes_partial_results_and_exits_1(fmus, tmp_path):
    out = tmp_path / "fail"
    proc = sdmrac("run", "--mode", "baseline", "--set", "controller.kr=400000", "--stop-time", "30",
                  "--build-dir", str(fmus["plant"].parent), "--out", str(out))
    assert proc.returncode == 1
    assert "plant failed at t = 20" in proc.stderr
    data = read_csv(out / "results.csv")
    assert 1990 < len(data) < 2100
    assert "failure" in (out / "metadata.json").read_text()


def test_the_run_summary_scores_the_true_state_under_sensor_noise(tmp_path):
    from cosim.cli import run_summary

    data = np.zeros(3, dtype=[(n, "f8") for n in ("time", "plant.phi", "plant.phi_true", "plant.p",
                                                  "plant.p_true", "controller.phi_m")])
    data["time"] = [0.0, 0.01, 0.02]
    data["plant.phi_true"] = [0.0, 0.3, 0.4]
    data["plant.phi"] = [0.5, -0.2, 0.9]  # truth plus noise
    data["controller.phi_m"] = [0.0, 0.1, 0.1]
    text = run_summary(data, "t", 0.01, "gauss-seidel", 1.0, [tmp_path / "results.csv"])
    assert f"RMS e_phi = {np.sqrt((0.04 + 0.09) / 3):.4g} rad (max |e_phi| = 0.3 rad)" in text


def test_a_compiler_that_fails_is_one_line_naming_it_with_exit_code_2(tmp_path):
    fake = tmp_path / "fakecc"
    fake.write_text("#!/bin/sh\necho 'fakecc: error: no such option -O2' >&2\nexit 4\n")
    fake.chmod(0o755)
    for cc, said in ((str(fake), "fakecc: error: no such option -O2"), ("/bin/false", "it printed nothing")):
        proc = subprocess.run([sys.executable, "-m", "cosim.cli", "build", "--force", "--build-dir",
                               str(tmp_path / "fmus")], capture_output=True, text=True, timeout=600,
                              env={**os.environ, "CC": cc})
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in proc.stderr
        assert f"the C compiler {cc} failed on fmu_loader.c" in lines[0] and said in lines[0]


def test_every_error_class_of_the_project_derives_from_the_one_base():
    from fmu_common.errors import SdmracError

    import cosim.archive, cosim.cli_types, cosim.ecos_cli, cosim.master, cosim.native_loader, cosim.ssp
    import cosim.experiments.execute, cosim.experiments.spec, cosim.experiments.sweep
    import fmu_common.state_codec, fmu_controller.config, fmu_controller.weights_file

    user_errors = [cosim.archive.ArchiveError, cosim.cli_types.UsageError, cosim.ecos_cli.EcosCliError,
                   cosim.master.MasterError, cosim.native_loader.LoaderError, cosim.ssp.SspError,
                   cosim.experiments.execute.ExecutionError, cosim.experiments.spec.SpecError,
                   cosim.experiments.sweep.SweepFileError, fmu_common.state_codec.StateFormatError,
                   fmu_controller.config.ConfigError, fmu_controller.weights_file.WeightsFileError]
    assert all(issubclass(cls, SdmracError) for cls in user_errors)


def test_a_software_failure_is_one_line_with_exit_code_1_and_a_traceback_with_debug(monkeypatch, capsys):
    import cosim.cli

    def broken(args):
        raise ZeroDivisionError("simulated bug")

    monkeypatch.setattr(cosim.cli, "cmd_validate", broken)
    assert cosim.cli.main(["validate", "x.fmu"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "internal error: ZeroDivisionError: simulated bug" in err[0] and "--debug" in err[0]
    with pytest.raises(ZeroDivisionError):
        cosim.cli.main(["--debug", "validate", "x.fmu"])


def test_a_string_parameter_that_reads_as_a_number_stays_text():
    from cosim.cli import parse_assignments
    from cosim.cli_types import setting

    assert parse_assignments(["controller.hidden_sizes=64", "controller.Gamma=5"])["controller"] == \
        {"hidden_sizes": "64", "Gamma": 5}
    assert setting("hidden_sizes=64") == ("hidden_sizes", "64") and setting("seed=3") == ("seed", 3)
