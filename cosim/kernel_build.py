"""Ship the controller's C kernel in the controller FMU (``sdmrac build``).

:mod:`fmu_controller.kernel_build` compiles the library; :func:`install_kernel` puts it in the
FMU's ``binaries/<platform>/`` beside the native loader, where :mod:`fmu_controller.kernel`
finds it.  A machine or compiler that cannot build it is refused at the build with
:class:`~fmu_controller.kernel_build.KernelError`, so an FMU never finds out at
instantiation.  :func:`recipe_digest` puts the kernel's sources, compiler and flags into the
controller FMU's build digest.
"""
from __future__ import annotations

import zipfile
from pathlib import Path

from fmu_controller.kernel_build import (LIBRARY_NAME, SOURCE_DIR, KernelError, cached_kernel,
                                         kernel_digest)

from .native_loader import PLATFORM_FOLDER

#: The package whose FMUs carry the kernel.
KERNEL_PACKAGE = SOURCE_DIR.parent


def carries_kernel(packages: tuple[Path, ...]) -> bool:
    """Whether an FMU bundling ``packages`` uses the kernel (the controller's package)."""
    return any(Path(p).resolve() == KERNEL_PACKAGE for p in packages)


def recipe_digest(packages: tuple[Path, ...]) -> str:
    """The part of an FMU's build digest that covers the kernel: :func:`kernel_digest` for an
    FMU that carries it, ``-`` for the others."""
    return kernel_digest() if carries_kernel(packages) else "-"


def install_kernel(fmu: Path, fmi_version: int) -> None:
    """Add the library to ``fmu``'s ``binaries/<platform>/``: the build of the current sources,
    compiler and flags (:func:`~fmu_controller.kernel_build.cached_kernel`; a compile takes
    half a minute, and every controller FMU of one build carries the same library)."""
    data = cached_kernel().read_bytes()
    name = f"binaries/{PLATFORM_FOLDER[fmi_version]}/{LIBRARY_NAME}"
    with zipfile.ZipFile(fmu, "a", zipfile.ZIP_DEFLATED) as z:
        if name in z.namelist():
            raise KernelError(f"{fmu.name} already has {name}")
        info = zipfile.ZipInfo(name, date_time=z.infolist()[0].date_time)
        info.external_attr = 0o755 << 16
        info.compress_type = zipfile.ZIP_DEFLATED
        z.writestr(info, data)
