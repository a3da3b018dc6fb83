"""Compile the controller's kernels (``fmu_controller/native/*.c``) and ship them in the FMU.

Every ``*.c`` of the folder goes into one shared library, :data:`fmu_controller.kernel.LIBRARY_NAME`,
compiled with the system's C compiler (``$CC``, else ``cc``) for baseline x86-64: the hot
functions carry run-time variants for x86-64-v3 (AVX2, FMA; ``native/kernel.h``), so a built
FMU runs on any x86-64 machine.  ``sdmrac build`` puts the library in the controller FMU's
``binaries/<platform>/`` (:func:`install_kernel`) and refuses, with :class:`KernelError`, a
machine or compiler that cannot build it, so an FMU never finds out at instantiation.  The
source tree compiles it on first use into a cache keyed by :func:`kernel_digest`
(:func:`cached_kernel`).
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from fmu_common.errors import SdmracError
from fmu_controller.kernel import LIBRARY_NAME

from .native_loader import PLATFORM_FOLDER, compiler

#: The kernels' sources: every *.c (and the shared header) of this folder.
SOURCE_DIR = Path(__file__).resolve().parent.parent / "fmu_controller" / "native"
#: The package whose FMUs carry the kernel.
KERNEL_PACKAGE = SOURCE_DIR.parent
_FLAGS = ("-std=gnu11", "-O2", "-fno-math-errno", "-Wall", "-Wextra", "-shared", "-fPIC",
          "-fvisibility=hidden", "-Wl,-z,defs")


class KernelError(SdmracError, RuntimeError):
    """The kernel cannot be compiled or loaded on this machine."""


def kernel_sources() -> list[Path]:
    """The files the library is compiled from, in a fixed order."""
    return sorted(p for p in SOURCE_DIR.iterdir() if p.suffix in (".c", ".h"))


def kernel_digest() -> str:
    """What a build of the library depends on: its sources, the compiler and the flags."""
    h = hashlib.sha256(f"{compiler()}\n{_FLAGS}\n".encode())
    for source in kernel_sources():
        h.update(source.name.encode())
        h.update(source.read_bytes())
    return h.hexdigest()


def kernel_unavailable() -> str | None:
    """Why the kernel cannot be built here, or ``None`` if it can be tried."""
    if sys.platform != "linux" or platform.machine() != "x86_64":
        return (f"the controller's C kernel is built for x86-64 Linux only (this is "
                f"{sys.platform} {platform.machine()})")
    if compiler() is None:
        return "no C compiler found for the controller's C kernel (set CC or install gcc)"
    return None


def compile_kernel(out: Path) -> Path:
    """Compile every kernel source into the shared library ``out`` and check that it loads."""
    why = kernel_unavailable()
    if why:
        raise KernelError(why)
    sources = [str(p) for p in kernel_sources() if p.suffix == ".c"]
    cmd = [compiler(), *_FLAGS, "-o", str(out), *sources, "-lm"]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as exc:
        raise KernelError(f"the C compiler {cmd[0]} cannot be run ({exc.strerror}); set CC to "
                          f"a working C compiler") from None
    if done.returncode != 0:
        lines = [line.strip() for line in (done.stderr + done.stdout).splitlines() if line.strip()]
        first = next((line for line in lines if "error" in line.lower()),
                     lines[-1] if lines else "it printed nothing")
        raise KernelError(f"the C compiler {cmd[0]} cannot build the controller's kernel (exit "
                          f"code {done.returncode}): {first}; set CC to a C compiler with GCC's "
                          f"target_clones (GCC 8 or later)")
    try:
        ctypes.CDLL(str(out))
    except OSError as exc:
        raise KernelError(f"the controller's kernel was compiled but does not load: {exc}") from None
    return out


def cache_dir() -> Path:
    """The source tree's build cache (``$XDG_CACHE_HOME/sdmrac/kernel``, else ``~/.cache``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "sdmrac" / "kernel"


def cached_kernel() -> Path:
    """The library of the current sources, compiled into :func:`cache_dir` if not there yet
    (atomically: processes building it at once each write their own file, then rename)."""
    path = cache_dir() / kernel_digest()[:20] / LIBRARY_NAME
    if path.is_file():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="build-", dir=path.parent) as tmp:
        built = compile_kernel(Path(tmp) / LIBRARY_NAME)
        os.replace(built, path)
    return path


def carries_kernel(packages: tuple[Path, ...]) -> bool:
    """Whether an FMU bundling ``packages`` uses the kernel (the controller's package)."""
    return any(Path(p).resolve() == KERNEL_PACKAGE for p in packages)


def recipe_digest(packages: tuple[Path, ...]) -> str:
    """The part of an FMU's build digest that covers the kernel: :func:`kernel_digest` for an
    FMU that carries it, ``-`` for the others."""
    return kernel_digest() if carries_kernel(packages) else "-"


def install_kernel(fmu: Path, fmi_version: int) -> None:
    """Add the library to ``fmu``'s ``binaries/<platform>/``, compiled afresh for it."""
    with tempfile.TemporaryDirectory(prefix="sdmrac-kernel-") as tmp:
        data = compile_kernel(Path(tmp) / LIBRARY_NAME).read_bytes()
    name = f"binaries/{PLATFORM_FOLDER[fmi_version]}/{LIBRARY_NAME}"
    with zipfile.ZipFile(fmu, "a", zipfile.ZIP_DEFLATED) as z:
        if name in z.namelist():
            raise KernelError(f"{fmu.name} already has {name}")
        info = zipfile.ZipInfo(name, date_time=z.infolist()[0].date_time)
        info.external_attr = 0o755 << 16
        info.compress_type = zipfile.ZIP_DEFLATED
        z.writestr(info, data)
