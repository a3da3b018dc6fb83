"""Build the project's FMUs with pythonfmu, reusing them while the sources are unchanged.

Each FMU is a pythonfmu script plus the project packages it imports, copied
into the FMU's ``resources/`` so the FMU needs only numpy, scipy and torch
from the host's Python.  A build is reused when the SHA-256 over the sources
and the pythonfmu version matches the stamp stored next to the FMU.
"""
from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pythonfmu
from pythonfmu.builder import FmuBuilder

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class FmuRecipe:
    """What goes into one FMU: the pythonfmu script and the packages it imports."""

    name: str
    script: Path
    packages: tuple[Path, ...]
    options: tuple[tuple[str, bool], ...] = ()

    def sources(self) -> list[Path]:
        files = [self.script]
        for pkg in self.packages:
            files += sorted(p for p in pkg.rglob("*.py") if "__pycache__" not in p.parts)
        return files

    def digest(self) -> str:
        h = hashlib.sha256(f"pythonfmu {pythonfmu.__version__}\n{self.options}\n".encode())
        for f in self.sources():
            h.update(str(f.relative_to(ROOT)).encode())
            h.update(f.read_bytes())
        return h.hexdigest()


#: Every FMU implements fmi2Get/SetFMUstate and (de)serialisation for real.
_STATE_OPTIONS = (("canGetAndSetFMUstate", True), ("canSerializeFMUstate", True))

RECIPES: dict[str, FmuRecipe] = {
    "plant": FmuRecipe(
        "WingRockPlant", ROOT / "fmu_plant" / "plant_fmu.py",
        (ROOT / "fmu_common", ROOT / "fmu_plant"), _STATE_OPTIONS),
    "controller": FmuRecipe(
        "SDMRACController", ROOT / "fmu_controller" / "controller_fmu.py",
        (ROOT / "fmu_common", ROOT / "fmu_controller"), _STATE_OPTIONS),
    "command": FmuRecipe(
        "ScenarioCommand", ROOT / "fmu_command" / "command_fmu.py",
        (ROOT / "fmu_common", ROOT / "fmu_command"), _STATE_OPTIONS),
}

DEFAULT_BUILD_DIR = Path("build") / "fmus"


def build_fmu(recipe: FmuRecipe, build_dir: Path = DEFAULT_BUILD_DIR, force: bool = False) -> tuple[Path, bool]:
    """Build one FMU into ``build_dir``; returns ``(path, rebuilt)``."""
    build_dir = Path(build_dir)
    build_dir.mkdir(parents=True, exist_ok=True)
    fmu = build_dir / f"{recipe.name}.fmu"
    stamp = build_dir / f"{recipe.name}.sha256"
    digest = recipe.digest()
    if not force and fmu.exists() and stamp.exists() and stamp.read_text().strip() == digest:
        return fmu, False
    with tempfile.TemporaryDirectory(prefix="sdmrac-build-", dir=build_dir) as tmp:
        built = FmuBuilder.build_FMU(recipe.script, dest=Path(tmp) / fmu.name,
                                     project_files=list(recipe.packages), **dict(recipe.options))
        os.replace(built, fmu)  # atomic: a half-written FMU never carries the final name
    stamp.write_text(digest + "\n")
    return fmu, True


def build_all(build_dir: Path = DEFAULT_BUILD_DIR, force: bool = False) -> dict[str, Path]:
    """Build every FMU of the project; returns ``{role: path}``."""
    return {role: build_fmu(recipe, build_dir, force)[0] for role, recipe in RECIPES.items()}
