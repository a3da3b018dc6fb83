"""The helpers around the ``ecos`` CLI bundled with ecospy."""
from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from cosim import ecos_runtime
from cosim.ecos_cli import ecos_env, ecos_executable, ecos_simulate_args
from tests.interop import require_ecospy

ROOT = Path(__file__).resolve().parent.parent


def test_ecos_cli_is_made_executable():
    require_ecospy()
    exe = ecos_executable()
    for name in ("ecos", "proxyfmu"):
        assert (exe.parent / name).stat().st_mode & stat.S_IXUSR


def test_ecos_arguments_avoid_the_short_run_crash_and_the_float_clock():
    args = ecos_simulate_args("loop.ssp", 0.05, 100.0, parameter_set="sdmrac")
    assert args[args.index("--stopTime") + 1] == repr(100.025)  # n h + h/2: exactly 2000 steps
    assert args[args.index("--parameterSet") + 1] == "sdmrac"
    with pytest.raises(ValueError, match="at least 10 steps"):
        ecos_simulate_args("loop.ssp", 0.1, 0.9)


def test_ecos_env_puts_the_tbb_wheels_library_on_the_search_path(monkeypatch, tmp_path):
    lib = tmp_path / "lib" / ecos_runtime.LIBTBB
    lib.parent.mkdir()
    lib.write_bytes(b"")
    monkeypatch.setattr(ecos_runtime, "wheel_libtbb", lambda: lib)
    env = ecos_env({"LD_LIBRARY_PATH": "/x/lib", "TMPDIR": "/t"})
    assert env == {"LD_LIBRARY_PATH": os.pathsep.join([str(lib.parent), "/x/lib"]), "TMPDIR": "/t"}


def test_without_any_libtbb_ecospy_is_refused_with_what_to_install(monkeypatch):
    def no_library(name, mode=0):
        raise OSError(f"{name}: cannot open shared object file")

    monkeypatch.setattr(ecos_runtime.ctypes, "CDLL", no_library)
    monkeypatch.setattr(ecos_runtime, "wheel_libtbb", lambda: None)
    with pytest.raises(ecos_runtime.EcosUnavailable, match=r"libtbb\.so\.12.*pip install tbb"):
        ecos_runtime.import_ecospy()


def test_the_tbb_wheel_provides_libtbb_where_the_system_has_none():
    path = ecos_runtime.wheel_libtbb()
    if path is None:
        pytest.skip(f"the tbb wheel is not installed: {ecos_runtime.INSTALL_HINT}")
    assert path.name == ecos_runtime.LIBTBB and path.is_file()
    assert ecos_runtime.library_dir() == path.parent


def test_module_runs_the_bundled_ecos_with_its_arguments():
    require_ecospy()
    shown = subprocess.run([sys.executable, "-m", "cosim.ecos_cli", "--version"], capture_output=True,
                           text=True, cwd=ROOT, timeout=60)
    assert shown.returncode == 0 and shown.stdout.strip(), shown.stderr
