"""The helpers around the ``ecos`` CLI bundled with ecospy."""
from __future__ import annotations

import stat
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.ecos_cli import ecos_executable, ecos_simulate_args

ROOT = Path(__file__).resolve().parent.parent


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


def test_module_runs_the_bundled_ecos_with_its_arguments():
    shown = subprocess.run([sys.executable, "-m", "cosim.ecos_cli", "--version"], capture_output=True,
                           text=True, cwd=ROOT, timeout=60)
    assert shown.returncode == 0 and shown.stdout.strip(), shown.stderr
