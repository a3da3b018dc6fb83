"""SSP export and hardened import: round trip, bit-identical runs, and refusal of unsafe archives."""
from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim.master import CoSimulation
from cosim.results import read_csv
from cosim.ssp import NS, PARAMETER_SET, SSD_NAME, Experiment, SspError, export_ssp, load_ssp
from cosim.system import CONNECTIONS, FMU_ORDER, closed_loop
from fmu_command.command_behaviour import SCENARIO
from fmu_common.scenarios import get_scenario
from fmu_controller.config import PARAMETERS

STEPS = get_scenario("steps")


@pytest.fixture(scope="module")
def archive(fmus, tmp_path_factory):
    return export_ssp(tmp_path_factory.mktemp("ssp") / "steps.ssp", "mrac", STEPS,
                      {"basis": "rbf", "Gamma": 5, "weights_file": ""}, {"W0": 2.0}, fmus, 0.02,
                      stop_time=30.0)


def _ssd(path) -> str:
    with zipfile.ZipFile(path) as zf:
        return zf.read(SSD_NAME).decode()


def test_export_then_load_round_trips_connections_bindings_and_experiment(archive, fmus, tmp_path):
    loaded, connections, parameters, experiment = load_ssp(archive, tmp_path / "x")
    assert list(loaded) == list(FMU_ORDER)
    assert {role: p.read_bytes() for role, p in loaded.items()} == \
        {role: fmus[role].read_bytes() for role in FMU_ORDER}
    assert connections == list(CONNECTIONS)
    codes = {v.name: v for v in (*PARAMETERS, SCENARIO)}  # choices are bound as the FMUs' codes
    assert parameters == {
        "command": {"scenario": codes["scenario"].code_of("steps")},
        "controller": {"mode": codes["mode"].code_of("mrac"), "basis": codes["basis"].code_of("rbf"),
                       "Gamma": 5.0, "weights_file": ""},
        "plant": {"phi0": STEPS.x0[0], "p0": STEPS.x0[1], "W0": 2.0}}
    assert type(parameters["controller"]["Gamma"]) is float  # typed from the FMU's Real
    assert experiment == Experiment(start_time=0.0, stop_time=30.0, step_size=0.02)


def test_ssd_uses_the_prefixes_libcosim_looks_up_and_one_set_name(archive):
    text = _ssd(archive)
    for prefix, uri in NS.items():
        assert f'xmlns:{prefix}="{uri}"' in text
    assert text.count(f'<ssv:ParameterSet version="1.0" name="{PARAMETER_SET}">') == 3
    assert '<osp:FixedStepAlgorithm baseStepSize="0.02"' in text
    assert ('<ssc:Annotation type="org.openmodelica"><oms:Annotations><oms:SimulationInformation>'
            '<oms:FixedStepMaster description="oms-ma" stepSize="0.02" />') in text
    assert '<ssd:Connector name="delta_a" kind="input"><ssc:Real' in text
    assert '<ssd:Connector name="mode" kind="parameter"><ssc:Integer' in text
    assert '<ssv:Parameter name="mode"><ssv:Integer value="1" />' in text
    assert 'name="sdmrac_steps"' in text


@pytest.mark.parametrize("name", ["sdmrac-paper", "1loop", "loop x", "_loop", ""])
def test_export_refuses_a_name_that_is_not_an_identifier(fmus, tmp_path, name):
    with pytest.raises(SspError, match=r"is not a valid SSP name: it must be a letter followed by "
                                       r"letters, digits or underscores \(\[A-Za-z\]\[A-Za-z0-9_\]\*\)"):
        export_ssp(tmp_path / "x.ssp", "mrac", STEPS, {}, {}, fmus, 0.02, name=name)
    assert not (tmp_path / "x.ssp").exists()


def test_export_refuses_an_unknown_choice_listing_the_choices(fmus, tmp_path):
    with pytest.raises(SspError, match="controller: basis = 'poly' is not valid; expected one of "
                                       "wing_rock, rbf"):
        export_ssp(tmp_path / "x.ssp", "mrac", STEPS, {"basis": "poly"}, {}, fmus, 0.02)


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_loaded_archive_runs_bit_identically_to_the_direct_loop(archive, fmus, tmp_path, algorithm):
    loaded, connections, parameters, exp = load_ssp(archive, tmp_path / "x")
    ssp = CoSimulation(loaded, connections, parameters, algorithm=algorithm).run(
        exp.stop_time, exp.step_size)
    direct = closed_loop(fmus, STEPS, {"mode": "mrac", "basis": "rbf", "Gamma": 5, "weights_file": ""},
                         {"W0": 2.0}, algorithm=algorithm).run(30.0, 0.02)
    for col in direct.columns:
        assert np.array_equal(ssp[col], direct[col]), col


def _tamper(archive, tmp_path, ssd=None, extra=()):
    out = tmp_path / "bad.ssp"
    with zipfile.ZipFile(archive) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == SSD_NAME and ssd is not None:
                data = ssd(data.decode()).encode()
            dst.writestr(info, data)
        for name, data in extra:
            dst.writestr(name, data)
    return out


@pytest.mark.parametrize("edit,message", [
    (lambda t: t.replace("?>", '?><!DOCTYPE x [<!ENTITY a "aaaa">]>', 1), "refused"),
    (lambda t: t.replace('name="sdmrac-steps">', 'name="&a;">', 1).replace(
        "?>", '?><!DOCTYPE x [<!ENTITY a SYSTEM "file:///etc/passwd">]>', 1), "refused"),
    (lambda t: t.replace('source="resources/WingRockPlant.fmu"', 'source="../WingRockPlant.fmu"'),
     "must be a relative path inside the archive"),
    (lambda t: t.replace('source="resources/WingRockPlant.fmu"', 'source="/etc/passwd"'),
     "must be a relative path inside the archive"),
    (lambda t: t.replace('source="resources/WingRockPlant.fmu"', 'source="file:///etc/passwd"'),
     "must be a relative path inside the archive"),
    (lambda t: t.replace("<ssd:ParameterBinding>", '<ssd:ParameterBinding source="p.ssv">', 1),
     "external parameter files"),
    (lambda t: t.replace("endConnector=\"phi\" />", 'endConnector="phi"><ssc:LinearTransformation '
                         'factor="2"/></ssd:Connection>', 1), "connection transformations"),
    (lambda t: t.replace('<ssv:Real value="5.0"', '<ssv:Real value="five"', 1), "'five' is not a valid Real"),
    (lambda t: t[:200], "not well-formed"),
])
def test_unsafe_or_unsupported_archives_are_refused(archive, tmp_path, edit, message):
    with pytest.raises(SspError, match=message):
        load_ssp(_tamper(archive, tmp_path, ssd=edit), tmp_path / "x")


def test_member_escaping_the_folder_is_refused(archive, tmp_path):
    from cosim.archive import ArchiveError

    with pytest.raises(ArchiveError, match="unsafe member name"):
        load_ssp(_tamper(archive, tmp_path, extra=[("../evil.txt", b"x")]), tmp_path / "x")
    assert not (tmp_path / "evil.txt").exists()


ROOT = Path(__file__).resolve().parent.parent


def sdmrac(*args, cwd=None):
    """The CLI in a subprocess; importable from any working directory."""
    path = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    env = {**os.environ, "PYTHONPATH": path}
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=600)


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_cli_run_of_an_exported_ssp_reproduces_the_direct_run(fmus, tmp_path, algorithm):
    build = str(fmus["plant"].parent)
    loop = ["--mode", "mrac", "--scenario", "paper", "--set", "controller.Gamma=5", "--step", "0.02",
            "--stop-time", "25"]
    proc = sdmrac("export-ssp", *loop, "--build-dir", build, "--out", str(tmp_path / "loop.ssp"))
    assert proc.returncode == 0, proc.stderr
    proc = sdmrac("run", "--ssp", str(tmp_path / "loop.ssp"), "--algorithm", algorithm,
                  "--out", str(tmp_path / "ssp"))
    assert proc.returncode == 0, proc.stderr
    proc = sdmrac("run", *loop, "--algorithm", algorithm, "--build-dir", build,
                  "--out", str(tmp_path / "direct"))
    assert proc.returncode == 0, proc.stderr
    ssp, direct = read_csv(tmp_path / "ssp" / "results.csv"), read_csv(tmp_path / "direct" / "results.csv")
    assert len(direct) == 1251 and set(ssp.dtype.names) == set(direct.dtype.names)
    for col in direct.dtype.names:
        assert np.array_equal(ssp[col], direct[col]), col
    assert (tmp_path / "ssp" / "run.png").is_file()
    assert '"ssp":' in (tmp_path / "ssp" / "metadata.json").read_text()


@pytest.mark.parametrize("args,fragment", [
    (["run", "--ssp", "missing.ssp"], "SSP file not found: missing.ssp"),
    (["run", "--ssp", "x.ssp", "--mode", "mrac", "--set", "plant.W0=1"],
     "--ssp cannot be combined with --mode, --set"),
    (["export-ssp", "--mode", "mrac"], "the following arguments are required: --out"),
    (["export-ssp", "--set", "controller.Gamma=-1", "--out", "x.ssp"], "Gamma = -1 is out of range"),
    (["export-ssp", "--set", "plant.W0=abc", "--out", "x.ssp"], "W0 = 'abc' is not a number"),
    (["export-ssp", "--set", "plant.W9=1", "--out", "x.ssp"], "unknown plant parameter(s): W9"),
    (["export-ssp", "--name", "sdmrac-paper", "--out", "x.ssp"],
     "--name 'sdmrac-paper' is not a valid SSP name: it must be a letter followed by letters, "
     "digits or underscores ([A-Za-z][A-Za-z0-9_]*)"),
    (["export-ssp", "--set", "controller.targets=mrgn", "--out", "x.ssp"],
     "targets = 'mrgn' is not valid; expected one of 'mrgen', 'measured'"),
])
def test_ssp_user_mistakes_give_one_line_and_exit_code_2(args, fragment, tmp_path):
    proc = sdmrac(*args, cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0] and "Traceback" not in proc.stderr


def test_cli_refuses_an_ssp_that_is_not_a_zip(tmp_path):
    (tmp_path / "x.ssp").write_text("not a zip")
    proc = sdmrac("run", "--ssp", str(tmp_path / "x.ssp"), cwd=tmp_path)
    assert proc.returncode == 2 and "not a readable zip archive" in proc.stderr
