"""The environment a native FMI host needs for the project's pythonfmu FMUs."""
from __future__ import annotations

import os
import stat
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy
import pytest

from cosim.native_host import ecos_executable, ecos_simulate_args, libpython, native_env

ROOT = Path(__file__).resolve().parent.parent


def test_env_preloads_libpython_and_points_python_at_this_environment():
    env = native_env({"LD_PRELOAD": "/x/other.so", "PYTHONPATH": "/x/mine", "PATH": "/bin"})
    first, rest = env["LD_PRELOAD"].split(" ", 1)
    assert first == str(libpython()) and Path(first).is_file() and "libpython" in Path(first).name
    assert rest == "/x/other.so"  # the user's preload is kept, after ours
    assert env["PYTHONHOME"] == sys.base_prefix
    paths = env["PYTHONPATH"].split(os.pathsep)
    assert str(Path(numpy.__file__).resolve().parent.parent) in [str(Path(p).resolve()) for p in paths]
    assert paths[-1] == "/x/mine" and env["PATH"] == "/bin"
    assert env["OPENBLAS_NUM_THREADS"] == "1"
    assert native_env({"OPENBLAS_NUM_THREADS": "4"})["OPENBLAS_NUM_THREADS"] == "4"


def test_libpython_is_the_running_interpreters_shared_library():
    assert libpython().parent == Path(sysconfig.get_config_var("LIBDIR"))
    assert libpython().name.startswith(f"libpython{sys.version_info.major}.{sys.version_info.minor}")


def test_ecos_cli_is_made_executable():
    exe = ecos_executable()
    for name in ("ecos", "proxyfmu"):
        assert (exe.parent / name).stat().st_mode & stat.S_IXUSR


def test_ecos_arguments_avoid_the_short_run_crash_and_the_float_clock():
    args = ecos_simulate_args("loop.ssp", 0.05, 100.0, parameter_set="sdmrac")
    assert args[args.index("--stopTime") + 1] == repr(100.025)  # n h + h/2: exactly 2000 steps
    assert args[args.index("--parameterSet") + 1] == "sdmrac"
    with pytest.raises(ValueError, match="at least 10 steps"):
        ecos_simulate_args("loop.ssp", 0.1, 0.9)


def test_module_prints_exports_and_runs_commands_in_the_environment():
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    shown = subprocess.run([sys.executable, "-m", "cosim.native_host"], capture_output=True, text=True,
                           env=env, timeout=60)
    assert shown.returncode == 0
    assert f"export PYTHONHOME={sys.base_prefix}" in shown.stdout.splitlines()
    ran = subprocess.run([sys.executable, "-m", "cosim.native_host", "env"], capture_output=True,
                         text=True, env=env, timeout=60)
    assert ran.returncode == 0 and f"LD_PRELOAD={libpython()}" in ran.stdout
    missing = subprocess.run([sys.executable, "-m", "cosim.native_host", "no-such-tool-here"],
                             capture_output=True, text=True, env=env, timeout=60)
    assert missing.returncode == 2 and missing.stderr.startswith("native_host: error:")
