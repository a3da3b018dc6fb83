"""Importing ecospy where the system has no oneTBB: its library is taken from PyPI's ``tbb`` wheel.

ecospy's native library (``libecosc.so``) and its ``ecos`` CLI are linked
against ``libtbb.so.12``, which ecospy does not bring along.  PyPI's ``tbb``
wheel (in the project's test extras) installs that library into the
environment's ``lib/`` folder, outside the loader's search path.  Loading it
once with ``RTLD_GLOBAL`` before ``import ecospy`` satisfies the dependency
inside this process; a native ``ecos`` process finds it through
``LD_LIBRARY_PATH`` (:func:`library_dir`).  A system-wide ``libtbb.so.12``
(Debian's ``libtbb12``) is used when there is one.

Every import of ecospy in the project and its tests goes through
:func:`import_ecospy`.
"""
from __future__ import annotations

import ctypes
import importlib
import importlib.metadata
from pathlib import Path
from types import ModuleType

LIBTBB = "libtbb.so.12"
#: What to tell a user whose environment cannot load ecospy.
INSTALL_HINT = "pip install tbb==2023.2.0 (in the test extras: pip install -e '.[test]')"


class EcosUnavailable(ImportError):
    """ecospy, or the oneTBB library it is linked against, cannot be loaded; the message says
    what to install."""


def wheel_libtbb() -> Path | None:
    """``libtbb.so.12`` as installed by the ``tbb`` wheel, or ``None`` if it is not installed."""
    try:
        files = importlib.metadata.files("tbb") or []
    except importlib.metadata.PackageNotFoundError:
        return None
    for f in files:
        if f.name == LIBTBB:
            path = Path(f.locate()).resolve()
            if path.is_file():
                return path
    return None


def library_dir() -> Path | None:
    """The folder of the wheel's ``libtbb.so.12``, for a native process's ``LD_LIBRARY_PATH``."""
    path = wheel_libtbb()
    return None if path is None else path.parent


def load_libtbb() -> None:
    """Make ``libtbb.so.12`` available to libraries loaded later in this process.

    Raises :class:`EcosUnavailable` if neither the system nor the ``tbb`` wheel provides it.
    """
    try:
        ctypes.CDLL(LIBTBB, mode=ctypes.RTLD_GLOBAL)  # system-wide (or already loaded)
        return
    except OSError:
        pass
    path = wheel_libtbb()
    if path is None:
        raise EcosUnavailable(f"ecospy needs {LIBTBB}, which neither the system nor the "
                              f"environment provides: {INSTALL_HINT}")
    try:
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
    except OSError as exc:
        raise EcosUnavailable(f"could not load {path} ({exc}): {INSTALL_HINT}") from None


def import_ecospy() -> ModuleType:
    """``import ecospy`` after :func:`load_libtbb`; :class:`EcosUnavailable` if it cannot load."""
    load_libtbb()
    try:
        return importlib.import_module("ecospy")
    except (ImportError, OSError) as exc:
        raise EcosUnavailable(f"ecospy cannot be imported ({exc}): pip install ecospy==0.7.2 "
                              f"(in the test extras: pip install -e '.[test]')") from None
