"""The ``ecos`` command-line simulator bundled with ecospy, a native FMI host.

The FMUs load in it like in any native host (their Linux binary starts
Python itself, see :mod:`cosim.native_loader`), so it needs no special
environment for them.  The CLI in the ecospy wheel needs four work-arounds,
applied by :func:`ecos_executable`, :func:`ecos_env` and
:func:`ecos_simulate_args`: the wheel installs the binaries without the
execute bit; they are linked against ``libtbb.so.12``, which PyPI's ``tbb``
wheel provides outside the loader's search path (:mod:`cosim.ecos_runtime`);
``ecos simulate`` dies with a floating
point exception when the run has fewer than 10 steps; and it accumulates
time as a floating-point sum, so ``--stopTime T`` can stop one step short:
the stop time is passed as ``T + h/2``.

As a command: ``python -m cosim.ecos_cli ARGS...`` runs the bundled ``ecos``
with ``ARGS`` (e.g. ``simulate --path loop.ssp ...``).
"""
from __future__ import annotations

import os
import stat
import sys
from pathlib import Path
from typing import Mapping, Sequence

from fmu_common.errors import SdmracError

from .ecos_runtime import EcosUnavailable, import_ecospy, library_dir

#: Shortest run ``ecos simulate`` survives (fewer steps: floating point exception).
ECOS_MIN_STEPS = 10


class EcosCliError(SdmracError, RuntimeError):
    """ecospy or its bundled binaries are missing."""


def ecos_executable() -> Path:
    """The ``ecos`` CLI bundled with ecospy, made executable (with its ``proxyfmu`` helper)."""
    try:
        ecospy = import_ecospy()
    except EcosUnavailable as exc:
        raise EcosCliError(str(exc)) from None
    binaries = Path(ecospy.__file__).parent / "binaries"
    for name in ("ecos", "proxyfmu"):
        exe = binaries / name
        if not exe.is_file():
            raise EcosCliError(f"{exe} not found in the ecospy package")
        mode = exe.stat().st_mode
        if mode & stat.S_IXUSR == 0:
            exe.chmod(mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    return binaries / "ecos"


def ecos_env(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """``base`` (default ``os.environ``) with the ``tbb`` wheel's library folder first on
    ``LD_LIBRARY_PATH``, where the ``ecos`` binary finds ``libtbb.so.12`` if the system has
    none; nothing else is added."""
    env = dict(os.environ if base is None else base)
    tbb = library_dir()
    if tbb is not None:
        env["LD_LIBRARY_PATH"] = os.pathsep.join(
            p for p in (str(tbb), env.get("LD_LIBRARY_PATH", "")) if p)
    return env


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
    """Run the bundled ``ecos`` with ``argv``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        os.execve(ecos_executable(), ["ecos", *argv], ecos_env())  # does not return
    except (EcosCliError, OSError) as exc:
        print(f"ecos_cli: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
