"""The FMUs in native FMI hosts (no Python in the host process), and how they find a Python.

fmusim (the FMI project's simulator) runs one FMU with inputs from a CSV
file; ``tests/native/fmil_loop.c`` on FMI Library (the loader of the FMI
Compliance Checker, OMSimulator and PyFMI) runs the closed loop of all three.
Every host is started with an empty environment.  The loader itself (the
FMUs' Linux binary, ``cosim/native/fmu_loader.c``) is checked first, without
any host.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest

from cosim.native_loader import (INTERPRETER_FILE, PLATFORM_FOLDER, PYTHON_VARIABLE, WRAPPED_NAME,
                                 exported_functions, loader_unavailable, recorded_interpreter)
from cosim.names import CHOICES
from cosim.system import closed_loop
from fmu_common.scenarios import get_scenario
from tests import native_hosts
from tests.native_hosts import clean_env, read_csv, write_csv

pytestmark = [pytest.mark.slow,  # native hosts: builds and runs C hosts
              pytest.mark.skipif(loader_unavailable() is not None, reason=str(loader_unavailable()))]

H = 0.01
ROLES = ("plant", "controller", "command")
MODEL = {"plant": "WingRockPlant", "controller": "SDMRACController", "command": "ScenarioCommand"}


@pytest.fixture(scope="module")
def hosts():
    native_hosts.require()
    return native_hosts.prefix()


@pytest.fixture(scope="module")
def fmil_loop(hosts, tmp_path_factory) -> Path:
    return native_hosts.compile_fmil_loop(tmp_path_factory.mktemp("fmil"))


def by_version(fmus, fmus3, version: int) -> dict[str, Path]:
    return fmus if version == 2 else fmus3


def unpack(fmu: Path, version: int, into: Path) -> Path:
    with zipfile.ZipFile(fmu) as z:
        z.extractall(into)
    return into / "binaries" / PLATFORM_FOLDER[version]


# ---------------------------------------------------------------- the loader, without a host
@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("role", ROLES)
def test_linux_binary_is_the_loader_and_links_no_python(fmus, fmus3, version, role, tmp_path):
    binaries = unpack(by_version(fmus, fmus3, version)[role], version, tmp_path)
    loader, wrapped = binaries / f"{MODEL[role]}.so", binaries / WRAPPED_NAME
    needed = subprocess.run(["readelf", "-d", str(loader)], capture_output=True, text=True).stdout
    undefined = subprocess.run(["nm", "-D", "--undefined-only", str(loader)], capture_output=True,
                               text=True).stdout.split()
    assert "libpython" not in needed and not [s for s in undefined if s.startswith(("Py", "_Py"))]
    wrapped_undefined = subprocess.run(["nm", "-D", "--undefined-only", str(wrapped)],
                                       capture_output=True, text=True).stdout
    assert "_Py_NoneStruct" in wrapped_undefined  # pythonfmu's own binary, which needs Python
    assert exported_functions(loader) == exported_functions(wrapped)  # every FMI function
    recorded = (tmp_path / "resources" / INTERPRETER_FILE).read_text().strip()
    assert recorded == recorded_interpreter() and os.path.samefile(recorded, sys.executable)



def test_windows_binaries_are_left_as_pythonfmu_built_them(fmus, fmus3):
    import pythonfmu
    import pythonfmu3

    originals = {2: Path(pythonfmu.__file__).parent / "resources/binaries/win64/pythonfmu-export.dll",
                 3: Path(pythonfmu3.__file__).parent / "resources/binaries/x86_64-windows/pythonfmu-export.dll"}
    folders = {2: "win64", 3: "x86_64-windows"}
    for version, built in ((2, fmus), (3, fmus3)):
        with zipfile.ZipFile(built["controller"]) as z:
            dll = z.read(f"binaries/{folders[version]}/SDMRACController.dll")
        assert dll == originals[version].read_bytes()


# ---------------------------------------------------------------- fmusim: one FMU, CSV inputs
def fmusim_inputs(role: str, n: int) -> np.ndarray | None:
    """Inputs of ``role`` over ``n`` steps: a roll manoeuvre with a command step at 2 s."""
    t = np.arange(n + 1) * H
    if role == "command":
        return None
    if role == "plant":
        table = np.zeros(n + 1, dtype=[("time", "f8"), ("delta_a", "f8")])
        table["delta_a"] = 0.5 * np.sin(2 * t)
    else:
        table = np.zeros(n + 1, dtype=[("time", "f8"), ("phi", "f8"), ("p", "f8"), ("r", "f8")])
        table["phi"], table["p"], table["r"] = 0.3 * np.sin(t), 0.3 * np.cos(t), (t >= 2.0) * 1.0
    table["time"] = t
    return table


# The controller's round due at 5 s starts when due (it would wait for the open loop's error
# to settle, past the end of the run): the test compares the hosts, not the schedule.
START_VALUES = {"controller": {"mode": CHOICES["mode"].code_of("sdmrac"), "swap_error_ratio": 0.0},
                "plant": {}, "command": {"scenario": CHOICES["scenario"].code_of("paper")}}


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("role", ROLES)
def test_every_fmu_runs_in_fmusim_and_equals_fmpy(hosts, fmus, fmus3, version, role, tmp_path):
    fmu = by_version(fmus, fmus3, version)[role]
    stop = 2.0 if role == "plant" else 6.0  # the open-loop plant leaves its bounds at 2.5 s;
    # the controller trains once, at 5 s
    inputs = fmusim_inputs(role, round(stop / H))
    cmd = [str(native_hosts.fmusim()), "--interface-type", "cs", "--stop-time", repr(stop),
           "--output-interval", repr(H), "--output-file", str(tmp_path / "out.csv")]
    for name, value in START_VALUES[role].items():
        cmd += ["--start-value", name, str(value)]
    if inputs is not None:
        cmd += ["--input-file", str(write_csv(tmp_path / "in.csv", inputs))]
    done = subprocess.run([*cmd, str(fmu)], env=clean_env(), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    native = read_csv(tmp_path / "out.csv")
    names = [n for n in native.dtype.names if n != "time"]
    reference = fmpy.simulate_fmu(str(fmu), stop_time=stop, output_interval=H, input=inputs,
                                  start_values=START_VALUES[role], output=names)
    assert len(native) == len(reference) == round(stop / H) + 1
    for name in names:  # fmusim writes 16 significant digits
        np.testing.assert_allclose(native[name], reference[name], rtol=1e-14, atol=1e-14, err_msg=name)
    if role == "controller":
        assert native["train_count"][-1] == 1


#: Pseudo-control hedging in fmusim: the controller clips its command to 1 rad/s^2 and hedges
#: with the measured actuator output, which the input file gives as a delayed, clipped command.
HEDGED = {"mode": CHOICES["mode"].code_of("mrac"), "hedging": CHOICES["hedging"].code_of("measured"),
          "delta_a_limit": "1.0", "delta_a_rate_limit": "20"}


@pytest.mark.parametrize("version", [2, 3])
def test_the_controller_hedges_in_fmusim_as_in_fmpy(hosts, fmus, fmus3, version, tmp_path):
    fmu = by_version(fmus, fmus3, version)["controller"]
    n, stop = 400, 4.0
    t = np.arange(n + 1) * H
    inputs = np.zeros(n + 1, dtype=[("time", "f8"), ("phi", "f8"), ("p", "f8"), ("r", "f8"),
                                    ("delta_a_applied", "f8")])
    inputs["time"] = t
    inputs["phi"], inputs["p"], inputs["r"] = 0.3 * np.sin(t), 0.3 * np.cos(t), (t >= 2.0) * 1.0
    inputs["delta_a_applied"] = np.clip(0.8 * np.sin(2 * (t - 0.03)), -0.7, 0.7)
    cmd = [str(native_hosts.fmusim()), "--interface-type", "cs", "--stop-time", repr(stop),
           "--output-interval", repr(H), "--output-file", str(tmp_path / "out.csv"),
           "--input-file", str(write_csv(tmp_path / "in.csv", inputs))]
    for name, value in HEDGED.items():
        cmd += ["--start-value", name, str(value)]
    done = subprocess.run([*cmd, str(fmu)], env=clean_env(), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    native = read_csv(tmp_path / "out.csv")
    names = ["delta_a", "delta_a_cmd", "hedge", "phi_m", "p_m", "e_phi", "W_norm"]
    start = {k: (v if k in CHOICES else float(v)) for k, v in HEDGED.items()}
    reference = fmpy.simulate_fmu(str(fmu), stop_time=stop, output_interval=H, input=inputs,
                                  start_values=start, output=names)
    assert len(native) == len(reference) == n + 1
    for name in names:  # fmusim writes 16 significant digits
        np.testing.assert_allclose(native[name], reference[name], rtol=1e-14, atol=1e-14, err_msg=name)
    assert np.abs(native["delta_a"]).max() <= 1.0 < np.abs(native["delta_a_cmd"]).max()
    assert np.abs(native["hedge"]).max() > 0.3


# ---------------------------------------------------------------- FMI Library: the closed loop
@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("mode", ["mrac", "sdmrac"])
def test_fmil_host_runs_the_closed_loop_bit_for_bit_as_our_master(fmil_loop, fmus, fmus3, version,
                                                                  mode, tmp_path):
    built = by_version(fmus, fmus3, version)
    scenario = get_scenario("paper")
    stop = 11.0  # two training rounds in sdmrac
    done = subprocess.run(
        [str(fmil_loop), str(tmp_path / "loop.csv"), repr(stop), repr(H), str(built["command"]),
         str(built["controller"]), str(built["plant"]),
         f"command.scenario={CHOICES['scenario'].code_of('paper')}",
         f"controller.mode={CHOICES['mode'].code_of(mode)}", f"plant.phi0={scenario.x0[0]!r}", f"plant.p0={scenario.x0[1]!r}"],
        env=clean_env(), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    native = read_csv(tmp_path / "loop.csv")
    ours = closed_loop(built, scenario, {"mode": mode}, command_fmu=True).run(stop, H).data
    assert len(native) == len(ours) == round(stop / H) + 1
    for name in native.dtype.names:
        assert np.array_equal(native[name], ours[name]), name  # 17 digits: exact
    assert np.abs(native["controller.e_phi"]).max() > 0 and native["command.r"].max() == 0.0


# ---------------------------------------------------------------- finding a Python
def fmusim_once(fmu: Path, tmp_path: Path, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(native_hosts.fmusim()), "--interface-type", "cs", "--stop-time", "0.1",
                           "--output-file", str(tmp_path / "out.csv"), str(fmu)],
                          env=clean_env(**env), capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("version", [2, 3])
def test_a_wrong_python_is_reported_through_the_logger_and_the_host_carries_on(hosts, fmus, fmus3,
                                                                              version, tmp_path):
    fmu = by_version(fmus, fmus3, version)["command"]
    not_python = fmusim_once(fmu, tmp_path, **{PYTHON_VARIABLE: "/bin/false"})
    missing = fmusim_once(fmu, tmp_path, **{PYTHON_VARIABLE: str(tmp_path / "no" / "python")})
    home = fmusim_once(fmu, tmp_path, PYTHONHOME=str(tmp_path / "no-home"))
    for done in (not_python, missing, home):
        assert done.returncode > 0  # an error status from the host, not a signal
        assert "Point the FMU" in done.stdout or PYTHON_VARIABLE in done.stdout
    assert "SDMRAC_FMU_PYTHON=/bin/false" in not_python.stdout and "not a working Python" in not_python.stdout
    assert "cannot be started (No such file or directory)" in missing.stdout
    assert "init_fs_encoding" in home.stdout and f"PYTHONHOME={tmp_path / 'no-home'}" in home.stdout


def test_a_python_without_numpy_is_named_with_the_missing_package(hosts, fmus, tmp_path):
    venv = tmp_path / "bare"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    done = fmusim_once(fmus["plant"], tmp_path, **{PYTHON_VARIABLE: str(venv / "bin" / "python")})
    assert done.returncode > 0
    assert "No module named 'numpy'" in done.stdout and "-m pip install numpy scipy" in done.stdout


def relocated(fmu: Path, dest: Path) -> Path:
    """A copy of ``fmu`` whose recorded interpreter is not on this machine, as after a move."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(dest, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == f"resources/{INTERPRETER_FILE}":
                data = b"/opt/nowhere/bin/python\n"
            dst.writestr(info, data)
    return dest


def test_an_fmu_copied_to_another_machine_runs_once_pointed_at_a_python(hosts, fmus, tmp_path):
    moved = relocated(fmus["plant"], tmp_path / "elsewhere" / "WingRockPlant.fmu")
    empty_path = tmp_path / "empty-path"
    empty_path.mkdir()  # no python3 on PATH either
    lost = fmusim_once(moved, tmp_path, PATH=str(empty_path))
    assert lost.returncode > 0
    assert "/opt/nowhere/bin/python, does not exist on this machine" in lost.stdout
    assert f"{PYTHON_VARIABLE}=/path/to/bin/python" in lost.stdout
    pointed = fmusim_once(moved, tmp_path, PATH=str(empty_path), **{PYTHON_VARIABLE: sys.executable})
    assert pointed.returncode == 0, pointed.stdout
    assert read_csv(tmp_path / "out.csv")["phi"][0] == pytest.approx(np.radians(1.0))


def test_a_passed_over_python_is_a_warning_and_python3_on_path_is_used(hosts, fmus, tmp_path):
    moved = relocated(fmus["plant"], tmp_path / "WingRockPlant.fmu")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    python3 = bin_dir / "python3"  # this environment's Python, found on PATH
    python3.write_text(f'#!/bin/sh\nexec "{sys.executable}" "$@"\n')
    python3.chmod(0o755)
    done = fmusim_once(moved, tmp_path, PATH=str(bin_dir))
    assert done.returncode == 0, done.stdout
    assert "[Warning]" in done.stdout
    assert "passed over the Python that built the FMU, /opt/nowhere/bin/python" in done.stdout
    assert f"started by this FMU" in done.stdout and sys.executable in done.stdout


@pytest.mark.parametrize("version", [2, 3])
def test_fmusim_state_files_continue_a_run(hosts, fmus, fmus3, version, tmp_path):
    """fmusim 0.0.39 passes the FMU state where fmi*FreeFMUstate expects a pointer to it (its
    FMIUtil.c): the loader recognises the state, frees it with a warning and returns OK, so
    ``--final-fmu-state-file`` and ``--initial-fmu-state-file`` work (before: SIGSEGV)."""
    plant = by_version(fmus, fmus3, version)["plant"]
    state = tmp_path / "after-1s.state"

    def fmusim(start: float, stop: float, out: str, *state_option: str) -> np.ndarray:
        done = subprocess.run([str(native_hosts.fmusim()), "--interface-type", "cs", "--start-time",
                               repr(start), "--stop-time", repr(stop), "--output-interval", repr(H),
                               "--output-file", str(tmp_path / out), *state_option, str(plant)],
                              env=clean_env(), capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stdout + done.stderr
        return read_csv(tmp_path / out)

    whole = fmusim(0.0, 2.0, "whole.csv")
    first = fmusim(0.0, 1.0, "first.csv", "--final-fmu-state-file", str(state))
    second = fmusim(1.0, 2.0, "second.csv", "--initial-fmu-state-file", str(state))
    n = round(1.0 / H)
    for name in whole.dtype.names:  # 16 digits written; the step sizes fmusim computes from its
        # clock differ by rounding between a run from 0 and one from 1 s
        np.testing.assert_allclose(first[name], whole[name][:n + 1], rtol=1e-15, err_msg=name)
        np.testing.assert_allclose(second[name], whole[name][n:], rtol=1e-13, atol=1e-13, err_msg=name)
