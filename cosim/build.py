"""Build the project's FMUs, reusing them while the sources are unchanged.

Each FMU is a pythonfmu (FMI 2.0) or pythonfmu3 (FMI 3.0) script plus the
project packages it imports, copied into the FMU's ``resources/`` so the FMU
needs only numpy and scipy (and torch for weights files) from the host's Python; ``bundle.json``
records the digest of each bundled package (see :mod:`fmu_common.provenance`).  On x86-64
Linux with a C compiler, the Linux binary becomes the native loader of
:mod:`cosim.native_loader`, so that hosts without Python load the FMU too.  Both versions of
an FMU share one behaviour class (see :mod:`fmu_common.slave_core`); their
scripts differ only in the adapter.  The FMI 3.0 FMUs go into the same
folder as ``<name>-fmi3.fmu``.  A build is reused when the SHA-256 over the
sources and the builder's version matches the stamp stored next to the FMU.
"""
from __future__ import annotations

import hashlib
import importlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pythonfmu
from pythonfmu.builder import FmuBuilder

from fmu_common.provenance import BUNDLE_FILE, package_digest, write_bundle

from . import kernel_build, native_loader

ROOT = Path(__file__).resolve().parent.parent
FMI_VERSIONS = (2, 3)


def _builder(fmi_version: int) -> tuple[str, Any]:
    """``(name and version, FmuBuilder)`` of the pythonfmu package for ``fmi_version``.

    pythonfmu3 is imported only for an FMI 3.0 build, so FMI 2.0 builds do not need it.
    """
    if fmi_version == 2:
        return f"pythonfmu {pythonfmu.__version__}", FmuBuilder
    if fmi_version == 3:
        import pythonfmu3

        return f"pythonfmu3 {pythonfmu3.__version__}", pythonfmu3.FmuBuilder
    raise ValueError(f"FMI version {fmi_version!r} is not supported; expected one of {FMI_VERSIONS}")


@dataclass(frozen=True)
class FmuRecipe:
    """What goes into one FMU: the pythonfmu(3) script and the packages it imports."""

    name: str
    script: Path
    packages: tuple[Path, ...]
    options: tuple[tuple[str, bool], ...] = ()
    fmi_version: int = 2

    @property
    def file_stem(self) -> str:
        """``name`` for FMI 2.0, ``name-fmi3`` for FMI 3.0 (same folder, distinct files)."""
        return self.name if self.fmi_version == 2 else f"{self.name}-fmi{self.fmi_version}"

    def sources(self) -> list[Path]:
        files = [self.script]
        for pkg in self.packages:
            files += sorted(p for p in pkg.rglob("*.py") if "__pycache__" not in p.parts)
        return files

    def digest(self) -> str:
        loader = native_loader.loader_digest() if native_loader.loader_unavailable() is None else "-"
        h = hashlib.sha256(f"{_builder(self.fmi_version)[0]}\n{self.options}\n{loader}\n".encode())
        h.update(kernel_build.recipe_digest(self.packages).encode())
        for f in self.sources():
            h.update(str(f.relative_to(ROOT)).encode())
            h.update(f.read_bytes())
        return h.hexdigest()


#: Every FMU implements fmi2Get/SetFMUstate and (de)serialisation for real.
_STATE_OPTIONS = (("canGetAndSetFMUstate", True), ("canSerializeFMUstate", True))
#: The same in FMI 3.0 (pythonfmu3 spells the options with a capital S).
_STATE_OPTIONS3 = (("canGetAndSetFMUState", True), ("canSerializeFMUState", True))

#: role -> (model name, package, FMI 2.0 script); the FMI 3.0 script is the same name + "3".
_FMUS = {
    "plant": ("WingRockPlant", "fmu_plant", "plant_fmu"),
    "controller": ("SDMRACController", "fmu_controller", "controller_fmu"),
    "command": ("ScenarioCommand", "fmu_command", "command_fmu"),
}


def _recipes(fmi_version: int) -> dict[str, FmuRecipe]:
    suffix, options = ("", _STATE_OPTIONS) if fmi_version == 2 else ("3", _STATE_OPTIONS3)
    return {role: FmuRecipe(name, ROOT / package / f"{script}{suffix}.py",
                            (ROOT / "fmu_common", ROOT / package), options, fmi_version)
            for role, (name, package, script) in _FMUS.items()}


#: The FMI 2.0 FMUs by role.
RECIPES: dict[str, FmuRecipe] = _recipes(2)
#: The FMI 3.0 FMUs by the same roles: the same behaviour classes on the FMI 3.0 adapter.
RECIPES_FMI3: dict[str, FmuRecipe] = _recipes(3)

DEFAULT_BUILD_DIR = Path("build") / "fmus"


def recipes(fmi_version: int = 2) -> dict[str, FmuRecipe]:
    """The recipes of one FMI version, by role (``plant``, ``controller``, ``command``)."""
    if fmi_version not in FMI_VERSIONS:
        raise ValueError(f"FMI version {fmi_version!r} is not supported; expected one of {FMI_VERSIONS}")
    return RECIPES if fmi_version == 2 else RECIPES_FMI3


def build_fmu(recipe: FmuRecipe, build_dir: Path = DEFAULT_BUILD_DIR, force: bool = False) -> tuple[Path, bool]:
    """Build one FMU into ``build_dir``; returns ``(path, rebuilt)``."""
    build_dir = Path(build_dir)
    build_dir.mkdir(parents=True, exist_ok=True)
    fmu = build_dir / f"{recipe.file_stem}.fmu"
    stamp = build_dir / f"{recipe.file_stem}.sha256"
    digest = recipe.digest()
    if not force and fmu.exists() and stamp.exists() and stamp.read_text().strip() == digest:
        return fmu, False
    with tempfile.TemporaryDirectory(prefix="sdmrac-build-", dir=build_dir) as tmp:
        builder = _builder(recipe.fmi_version)[1]
        bundle = write_bundle(recipe.packages, Path(tmp) / BUNDLE_FILE)
        project_files = [*recipe.packages, bundle]
        if recipe.fmi_version == 2:
            built = builder.build_FMU(recipe.script, dest=Path(tmp) / fmu.name,
                                      project_files=project_files, **dict(recipe.options))
        else:
            # pythonfmu3 executes a temporary copy of the script with the copy first on sys.path,
            # so the project packages it imports would stay bound to that deleted copy (and the
            # next build would miss their other modules).  Import the script from the sources
            # first, as pythonfmu does for FMI 2.0; pythonfmu3 names the file after the model.
            importlib.import_module(f"{recipe.script.parent.name}.{recipe.script.stem}")
            built = builder.build_FMU(recipe.script, dest=tmp, project_files=project_files,
                                      **dict(recipe.options))
        if native_loader.loader_unavailable() is None:
            native_loader.install_loader(Path(built), recipe.fmi_version)
        if kernel_build.carries_kernel(recipe.packages):
            kernel_build.install_kernel(Path(built), recipe.fmi_version)
        os.replace(built, fmu)  # atomic: a half-written FMU never carries the final name
    stamp.write_text(digest + "\n")
    return fmu, True


def missing_build_dir(build_dir: Path | None) -> str | None:
    """For commands that use the FMUs: why ``build_dir`` (given by the user) cannot be used.

    ``None`` (the default folder) is fine: it is created and the FMUs are built
    on first use, so a fresh clone runs any command.  A folder the user names
    must exist: a typo would otherwise get a fresh set of FMUs silently (only
    ``sdmrac build`` creates the folder it is given).  Inside an existing folder,
    missing or outdated FMUs are built as usual.
    """
    if build_dir is None or Path(build_dir).is_dir():
        return None
    what = "is not a folder" if Path(build_dir).exists() else "does not exist"
    return (f"--build-dir {build_dir} {what}; create it with 'sdmrac build --build-dir "
            f"{build_dir}', or leave --build-dir out to use {DEFAULT_BUILD_DIR}")


def build_all(build_dir: Path = DEFAULT_BUILD_DIR, force: bool = False,
              fmi_version: int = 2) -> dict[str, Path]:
    """Build every FMU of the project for one FMI version; returns ``{role: path}``."""
    return {role: build_fmu(recipe, build_dir, force)[0]
            for role, recipe in recipes(fmi_version).items()}


def sources_digest(roles: tuple[str, ...] = ("plant", "controller")) -> str:
    """The first 12 hex digits of a SHA-256 over the packages the FMUs of ``roles`` bundle
    (:func:`fmu_common.provenance.package_digest` of each): what a committed result computed by
    those FMUs records, so a test can tell when the sources have changed since."""
    packages = sorted({p for role in roles for p in RECIPES[role].packages}, key=lambda p: p.name)
    text = "".join(f"{p.name} {package_digest(p)}\n" for p in packages)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def written_by(command: str) -> str:
    """The first line of a committed Markdown output: the command that wrote it and the FMU
    sources it ran (:func:`sources_digest`); ``tests/test_docs_current.py`` compares it with
    the sources of the tree, so a stale copy in ``docs/`` fails the tests."""
    return (f"<!-- written by `{command}` with the FMUs of sources {sources_digest()}; "
            f"regenerate, do not edit -->")
