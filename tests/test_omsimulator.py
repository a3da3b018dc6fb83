"""OpenModelica's OMSimulator runs the exported SSP archives unmodified and the raw FMUs through
its Lua API, and gets what ``sdmrac run`` gets.

OMSimulator steps the FMUs like this project's default ``gauss-seidel`` master; its clock is a
floating-point sum, so at h = 0.01 s the results differ from ours by rounding (about 1e-12) and at
h = 2^-7 s, where the sum is exact, they match bit for bit.  Results are read from its MAT file
(its CSV has 12 significant digits), which holds two rows per communication point: the last one
is the consistent one.  OMSimulator is built by ``bash .ci/native-hosts`` (tests/native_hosts.py).
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from cosim.names import fmu_values
from cosim.system import closed_loop
from fmu_common.scenarios import get_scenario
from tests import native_hosts

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
PAPER = get_scenario("paper")
#: Lines of OMSimulator's output that must not appear: errors, warnings, an algebraic loop.
TROUBLE = re.compile(r"^(error|warning):|Alg\. loop|algebraic loop", re.IGNORECASE | re.MULTILINE)


@pytest.fixture(scope="module")
def oms():
    native_hosts.require_omsimulator()
    return native_hosts.omsimulator()


def read_mat(path: Path) -> dict[str, np.ndarray]:
    """OMSimulator's result file (a MAT v4 'binTrans' trajectory) as ``{name: values}``, one
    value per communication point (the last of its rows at each time)."""
    mat = scipy.io.loadmat(str(path), chars_as_strings=False)
    names = ["".join(column).rstrip(" \x00") for column in np.asarray(mat["name"]).T]
    info = mat["dataInfo"]
    columns = {}
    for j, name in enumerate(names):
        which, index = int(info[0, j]) or 2, int(info[1, j])  # 0: the time, in data_2's row 1
        columns[name] = np.sign(index) * mat[f"data_{which}"][abs(index) - 1]
    time = columns[names[0]]
    last = np.r_[time[1:] != time[:-1], True]
    return {name: values[last] if values.shape == time.shape else values
            for name, values in columns.items()}


def column(result: dict[str, np.ndarray], ref: str) -> np.ndarray:
    """The column of ``ref`` (``plant.phi``) whatever model and system names prefix it."""
    found = [name for name in result if name.endswith(f".{ref}")]
    assert len(found) == 1, (ref, found)
    return result[found[0]]


def run_oms(oms: Path, args: list[str], cwd: Path) -> str:
    done = subprocess.run([str(oms), *args], cwd=cwd, env=native_hosts.clean_env(HOME=str(cwd)),
                          capture_output=True, text=True, timeout=900)
    output = done.stdout + done.stderr
    assert done.returncode == 0, output[-3000:]
    assert not TROUBLE.search(output), TROUBLE.findall(output)
    return output


def export(fmus, tmp_path: Path, mode: str, step: float) -> Path:
    """``sdmrac export-ssp`` in a subprocess, as a user runs it."""
    out = tmp_path / f"{mode}.ssp"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    done = subprocess.run([sys.executable, "-m", "cosim.cli", "export-ssp", "--mode", mode, "--step",
                           repr(step), "--build-dir", str(fmus["plant"].parent), "--out", str(out)],
                          capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stderr
    return out


def ours(fmus, mode: str, step: float, stop: float):
    """What ``sdmrac run --mode MODE --step STEP`` computes (the same call)."""
    return closed_loop(fmus, PAPER, {"mode": mode}).run(stop, step)


def compare(got: dict[str, np.ndarray], want, points: int, tolerance: float) -> dict[str, float]:
    assert len(got["time"]) == len(want["time"]) == points + 1
    deviation = {}
    for ref in ("plant.phi", "controller.delta_a"):
        deviation[ref] = float(np.max(np.abs(column(got, ref) - want[ref])))
        assert deviation[ref] <= tolerance, (ref, deviation[ref])
    print(f"OMSimulator vs sdmrac run: {deviation}")
    return deviation


# h = 0.01 s over the paper's 100 s (10 000 points), and h = 2^-7 s bit for bit: 100 s of mrac,
# 20 s of sdmrac (three training rounds; its 100 s take OMSimulator about 3x ours).
@pytest.mark.parametrize("mode,step,stop,tolerance", [
    ("mrac", 0.01, 100.0, 1e-9), ("sdmrac", 0.01, 100.0, 1e-9),
    ("mrac", 2.0 ** -7, 100.0, 0.0), ("sdmrac", 2.0 ** -7, 20.0, 0.0)])
def test_the_command_line_runs_the_exported_archive_as_sdmrac_run(oms, fmus, tmp_path, mode, step,
                                                                  stop, tolerance):
    archive = export(fmus, tmp_path, mode, step)
    run_oms(oms, [str(archive), f"--stopTime={stop!r}", "--resultFile=result.mat"], tmp_path)
    got = read_mat(tmp_path / "result.mat")
    want = ours(fmus, mode, step, stop)
    compare(got, want, round(stop / step), tolerance)
    assert np.max(np.abs(want["controller.u_ad"])) > 0  # the adaptive element acted


LUA = """\
oms_setTempDirectory("{tmp}")
oms_newModel("loop")
oms_addSystem("loop.root", oms_system_wc)
{submodels}
{connections}
oms_setSolver("loop.root", oms_solver_wc_ma)
oms_setFixedStepSize("loop.root", {step!r})
oms_setStopTime("loop", {stop!r})
oms_setResultFile("loop", "result.mat")
{values}
for _, call in ipairs({{oms_instantiate, oms_initialize, oms_simulate, oms_terminate, oms_delete}}) do
  if call("loop") ~= oms_status_ok then error("an OMSimulator call failed") end
end
"""


def test_its_lua_api_runs_a_loop_of_the_raw_fmus_as_our_master(oms, fmus, tmp_path):
    """The three FMUs added one by one, connected and given their parameters through the API
    (choices by their Integer codes), stepped 20 s at h = 2^-7 s: bit for bit ours."""
    from cosim.system import CONNECTIONS, FMU_ORDER, loop_parameters
    from fmpy import read_model_description

    mode, step, stop = "mrac", 2.0 ** -7, 20.0
    setters = {"Real": ("oms_setReal", repr), "Integer": ("oms_setInteger", str)}
    values = []
    for role, given in loop_parameters(PAPER, {"mode": mode, "basis": "wing_rock"}).items():
        declared = {v.name: v.type for v in read_model_description(str(fmus[role])).modelVariables}
        for name, value in fmu_values(given, declared).items():
            setter, text = setters[declared[name]]
            values.append(f'{setter}("loop.root.{role}.{name}", {text(value)})')
    script = LUA.format(
        tmp=tmp_path, step=step, stop=stop, values="\n".join(values),
        submodels="\n".join(f'oms_addSubModel("loop.root.{role}", "{fmus[role]}")' for role in FMU_ORDER),
        connections="\n".join(f'oms_addConnection("loop.root.{src}", "loop.root.{dst}")'
                              for src, dst in CONNECTIONS))
    (tmp_path / "loop.lua").write_text(script)
    run_oms(oms, ["loop.lua"], tmp_path)
    compare(read_mat(tmp_path / "result.mat"), ours(fmus, mode, step, stop), round(stop / step), 0.0)
