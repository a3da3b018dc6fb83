"""What the ``sdmrac`` commands share: the user-mistake error, the argparse value types, and the
``--build-dir`` option with the FMUs it holds.

Commands (:mod:`cosim.cli`, :mod:`cosim.experiments.commands`) raise
:class:`UsageError` for a user mistake; the command line prints its message
in one line and exits with code 2.  The value types reject bad option values
with a message naming the value, which argparse reports the same way.
"""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Callable, Iterable

from fmu_common.errors import SdmracError

from .build import DEFAULT_BUILD_DIR, build_fmu, missing_build_dir, recipes


class UsageError(SdmracError):
    """A user mistake: reported in one line with exit code 2."""


def parse_value(text: str, declared: str | None = None) -> int | float | str:
    """The value of a ``NAME=VALUE`` setting: the text for a ``declared`` String parameter
    (``hidden_sizes=64`` is the text ``"64"``), else an int if it reads as one, else a float,
    else the text (which the parameter's own check then reports)."""
    if declared == "String":
        return text
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def setting(text: str) -> tuple[str, int | float | str]:
    """An argparse type: a controller setting ``NAME=VALUE`` as ``(NAME, parse_value(VALUE))``,
    typed as the controller parameter of that name declares."""
    from .names import CONTROLLER_PARAMETERS

    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=VALUE")
    declared = CONTROLLER_PARAMETERS.get(name)
    return name, parse_value(value, declared.type if declared else None)


def int_at_least(minimum: int, meaning: str) -> Callable[[str], int]:
    """An argparse type: an integer ``>= minimum``; ``meaning`` completes the error message."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} must be {meaning}")
        return value
    return parse


positive_int = int_at_least(1, "at least 1")


def positive_float(text: str) -> float:
    """An argparse type: a number ``> 0``."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{value:g} must be positive")
    return value


def add_build_dir_option(p: argparse.ArgumentParser, creates: bool = False) -> None:
    """``--build-dir``: where the FMUs are; only a command that ``creates`` it makes a missing one."""
    p.add_argument("--build-dir", type=Path, default=DEFAULT_BUILD_DIR if creates else None,
                   help=f"folder of the built FMUs (default {DEFAULT_BUILD_DIR}"
                        f"{'; created if missing' if creates else '; a folder given here must exist'})")


def built_fmus(build_dir: Path | None, fmi_version: int = 2, roles: Iterable[str] | None = None,
               force: bool = False, verbose: bool = False) -> dict[str, Path]:
    """The FMUs of ``roles`` (default all) in ``build_dir``, built where missing or outdated.

    ``None`` is the default folder, created on first use; a folder the user names must exist
    unless ``verbose`` (``sdmrac build``, which creates it and reports every FMU; other commands
    report only what they rebuilt).  See :func:`cosim.build.missing_build_dir`.
    """
    if not verbose:
        problem = missing_build_dir(build_dir)
        if problem:
            raise UsageError(problem)
    folder = DEFAULT_BUILD_DIR if build_dir is None else build_dir
    available = recipes(fmi_version)
    paths = {}
    for role in (available if roles is None else roles):
        paths[role], rebuilt = build_fmu(available[role], folder, force=force)
        if verbose or rebuilt:
            print(f"{'built ' if rebuilt else 'up to date'} {paths[role]}")
    return paths
