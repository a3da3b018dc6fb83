"""Compile the controller's kernels (``native/*.c`` of this package) into one shared library.

Every ``*.c`` of ``native/`` goes into :data:`LIBRARY_NAME`, compiled with
the system's C compiler (``$CC``, else ``cc``) for baseline x86-64: the hot functions carry
run-time variants for x86-64-v3 (AVX2, FMA; ``native/kernel.h``), so a built library runs on
any x86-64 machine with glibc 2.22 or later (the library links glibc's vector math,
libmvec).  ``sdmrac build`` ships it in the controller FMU
(:mod:`cosim.kernel_build`); the source tree compiles it on first use into a cache keyed by
:func:`kernel_digest` (:func:`cached_kernel`, used by :mod:`fmu_controller.kernel`).
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from fmu_common.errors import SdmracError

#: The kernels' shared library, one per FMU or source tree.
LIBRARY_NAME = "libsdmrac_kernel.so"
#: The kernels' sources: every *.c (and the shared header) of this folder.
SOURCE_DIR = Path(__file__).resolve().parent / "native"
_FLAGS = ("-std=gnu11", "-O3", "-fno-math-errno", "-Wall", "-Wextra", "-shared", "-fPIC",
          "-fvisibility=hidden", "-Wl,-z,defs")
#: glibc's vector math (libmvec, glibc >= 2.22: native/normals.c) and its math library.
_LIBS = ("-lmvec", "-lm")


class KernelError(SdmracError, RuntimeError):
    """The kernel cannot be compiled or loaded on this machine."""


def compiler() -> str | None:
    """The C compiler to use: ``$CC`` if set, else ``cc`` on PATH (None if there is none)."""
    return shutil.which(os.environ.get("CC") or "cc")


def kernel_sources() -> list[Path]:
    """The files the library is compiled from, in a fixed order."""
    return sorted(p for p in SOURCE_DIR.iterdir() if p.suffix in (".c", ".h"))


def kernel_digest() -> str:
    """What a build of the library depends on: its sources, the compiler and the flags."""
    h = hashlib.sha256(f"{compiler()}\n{_FLAGS}\n{_LIBS}\n".encode())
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
    cmd = [compiler(), *_FLAGS, "-o", str(out), *sources, *_LIBS]
    run_compiler(cmd, KernelError, "cannot build the controller's kernel",
                 "set CC to a C compiler with GCC's target_clones (GCC 8 or later)")
    try:
        ctypes.CDLL(str(out))
    except OSError as exc:
        raise KernelError(f"the controller's kernel was compiled but does not load: {exc}") from None
    return out


def run_compiler(cmd: list[str], error: type[Exception], failed: str, advice: str) -> None:
    """Run the C compiler command ``cmd``; on failure raise ``error`` in one line: that the
    compiler ``failed`` (with its exit code and the line of its output that says why), then
    ``advice``."""
    try:
        done = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as exc:
        raise error(f"the C compiler {cmd[0]} cannot be run ({exc.strerror}); set CC to a "
                    f"working C compiler") from None
    if done.returncode != 0:
        lines = [line.strip() for line in (done.stderr + done.stdout).splitlines() if line.strip()]
        first = next((line for line in lines if "error" in line.lower()),
                     lines[-1] if lines else "it printed nothing")
        raise error(f"the C compiler {cmd[0]} {failed} (exit code {done.returncode}): {first}; "
                    f"{advice}")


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
