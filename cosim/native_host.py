"""Run the project's FMUs in a native (non-Python) FMI host, such as ecos's ``ecos`` CLI.

A pythonfmu FMU embeds CPython through ``libpythonfmu-export.so``, which is
not linked against libpython: inside a Python host the interpreter is
already loaded, but a native host must

* preload the shared libpython of the interpreter that has numpy and scipy
  (``LD_PRELOAD``; without it the host crashes with a segfault),
* point the embedded interpreter at its standard library (``PYTHONHOME``)
  and at the environment's site-packages (``PYTHONPATH``): a failed import
  inside a pythonfmu FMU crashes a native host instead of reporting an error,
* keep numpy's OpenBLAS to one thread (``OPENBLAS_NUM_THREADS=1`` unless
  set): the library destructor of OpenBLAS joins its thread pool at process
  exit, after the host has unloaded the FMU libraries, and that
  intermittently aborts the host with "corrupted double-linked list" (about
  one ``ecos simulate`` run in ten, always after the results were written;
  none in 60 runs with one thread).  The FMUs' matrices are small: a
  training round of the default network takes the same time with one
  thread as with two, so the thread pool gains nothing.

:func:`native_env` builds that environment for the running interpreter.  The
``ecos`` CLI shipped in the ecospy wheel needs three more work-arounds,
applied by :func:`ecos_executable` and :func:`ecos_simulate_args`: the wheel
installs the binaries without the execute bit; ``ecos simulate`` dies with a
floating point exception when the run has fewer than 10 steps; and it
accumulates time as a floating-point sum, so ``--stopTime T`` can stop one
step short: the stop time is passed as ``T + h/2``.

As a command: ``python -m cosim.native_host CMD ARGS...`` runs ``CMD`` with
the environment (``ecos`` means the binary bundled with ecospy);
``python -m cosim.native_host`` prints it as shell ``export`` lines.
"""
from __future__ import annotations

import os
import shlex
import site
import stat
import sys
import sysconfig
from pathlib import Path
from typing import Mapping, Sequence

#: What :func:`native_env` sets.
NATIVE_VARIABLES = ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH", "OPENBLAS_NUM_THREADS")
#: Shortest run ``ecos simulate`` survives (fewer steps: floating point exception).
ECOS_MIN_STEPS = 10


class NativeHostError(RuntimeError):
    """The running Python cannot be embedded by a native host, or a tool is missing."""


def libpython() -> Path:
    """The shared libpython of the running interpreter (e.g. ``libpython3.11.so.1.0``)."""
    libdir = sysconfig.get_config_var("LIBDIR")
    name = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY")
    if not sysconfig.get_config_var("Py_ENABLE_SHARED") or not libdir or not name:
        raise NativeHostError(f"{sys.executable} was built without a shared libpython; a native "
                              f"host cannot load pythonfmu FMUs with it (use a Python built with "
                              f"--enable-shared)")
    path = Path(libdir) / name
    if not path.is_file():
        raise NativeHostError(f"shared libpython not found at {path}")
    return path


def site_packages() -> list[str]:
    """The running environment's site-packages folders, where numpy, scipy and torch live."""
    paths = sysconfig.get_paths()
    candidates = [paths["purelib"], paths["platlib"], *site.getsitepackages()]
    return [p for p in dict.fromkeys(candidates) if Path(p).is_dir()]


def native_env(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """``base`` (default ``os.environ``) plus the variables of :data:`NATIVE_VARIABLES`.

    Existing ``LD_PRELOAD`` and ``PYTHONPATH`` entries are kept after ours, and
    an existing ``OPENBLAS_NUM_THREADS`` is respected.
    """
    env = dict(os.environ if base is None else base)
    env["LD_PRELOAD"] = _join(str(libpython()), env.get("LD_PRELOAD", ""), sep=" ")
    env["PYTHONHOME"] = sys.base_prefix
    env["PYTHONPATH"] = _join(*site_packages(), env.get("PYTHONPATH", ""), sep=os.pathsep)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    return env


def _join(*parts: str, sep: str) -> str:
    return sep.join(p for p in parts if p)


def ecos_executable() -> Path:
    """The ``ecos`` CLI bundled with ecospy, made executable (with its ``proxyfmu`` helper)."""
    try:
        import ecospy
    except ImportError as exc:
        raise NativeHostError(f"ecospy is not installed ({exc})") from None
    binaries = Path(ecospy.__file__).parent / "binaries"
    for name in ("ecos", "proxyfmu"):
        exe = binaries / name
        if not exe.is_file():
            raise NativeHostError(f"{exe} not found in the ecospy package")
        mode = exe.stat().st_mode
        if mode & stat.S_IXUSR == 0:
            exe.chmod(mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    return binaries / "ecos"


def ecos_simulate_args(ssp: str | Path, step_size: float, stop_time: float,
                       parameter_set: str | None = None, log_level: str = "warn") -> list[str]:
    """Arguments of ``ecos simulate`` for exactly ``round(stop_time / step_size)`` steps.

    Writes ``<ssp stem>.csv`` into the working directory (and leaves its
    unpacked copy of an ``.ssp`` in ``$TMPDIR/ecos_ssp_<uuid>``).  Raises
    :class:`ValueError` for runs shorter than :data:`ECOS_MIN_STEPS` steps,
    which the CLI does not survive.
    """
    n = round(stop_time / step_size)
    if n < ECOS_MIN_STEPS:
        raise ValueError(f"ecos simulate needs at least {ECOS_MIN_STEPS} steps; "
                         f"{stop_time:g} s / {step_size:g} s gives {n}")
    args = [str(ecos_executable()), "simulate", "--path", str(ssp), "--stepSize", repr(step_size),
            "--stopTime", repr(n * step_size + step_size / 2), "-l", log_level]
    if parameter_set:
        args += ["--parameterSet", parameter_set]
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Print the environment as ``export`` lines, or run a command in it."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        env = native_env()
        if not argv:
            for name in NATIVE_VARIABLES:
                print(f"export {name}={shlex.quote(env[name])}")
            return 0
        if argv[0] == "ecos":
            argv[0] = str(ecos_executable())
        os.execvpe(argv[0], argv, env)  # does not return
    except (NativeHostError, OSError) as exc:
        print(f"native_host: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
