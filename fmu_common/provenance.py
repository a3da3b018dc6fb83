"""Which sources an FMU runs: detecting a host's different copy of the project's packages.

pythonfmu puts an FMU's ``resources/`` folder first on ``sys.path`` and imports
its script, but a package that the host process has already imported (this
project's own tools import ``fmu_common`` and ``fmu_controller``) is taken
from ``sys.modules``: the FMU then runs the host's copy, not its own.  That is
harmless when both come from the same sources, which the build guarantees
for this project's master; otherwise the FMU would silently compute with
other code.  So every FMU carries ``bundle.json`` with the SHA-256 of each
package it bundles, and at instantiation a copy imported from elsewhere with
a different digest is reported as a warning through the FMI logger.
"""
from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Iterable

BUNDLE_FILE = "bundle.json"


def package_digest(directory: Path) -> str:
    """SHA-256 over the relative paths and contents of a package's ``.py`` files."""
    h = hashlib.sha256()
    for f in sorted(p for p in Path(directory).rglob("*.py") if "__pycache__" not in p.parts):
        h.update(f.relative_to(directory).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def write_bundle(packages: Iterable[Path], path: Path) -> Path:
    """Write ``{package name: digest}`` of the bundled packages to ``path``."""
    path.write_text(json.dumps({p.name: package_digest(p) for p in packages}, sort_keys=True))
    return path


def foreign_packages(resources: str | None) -> list[str]:
    """Messages for bundled packages that this process runs from a different copy."""
    if not resources:
        return []
    root = Path(resources)
    try:
        bundle = json.loads((root / BUNDLE_FILE).read_text())
    except (OSError, ValueError):
        return []
    problems = []
    for name, digest in sorted(bundle.items()):
        module = sys.modules.get(name)
        origin = getattr(module, "__file__", None)
        if origin is None:
            continue
        directory = Path(origin).resolve().parent
        if directory == (root / name).resolve() or package_digest(directory) == digest:
            continue
        problems.append(f"package {name} is already imported in this process from {directory}, "
                        f"whose sources differ from the copy built into this FMU; the imported "
                        f"copy runs (use FMUs built from the same version of the project)")
    return problems
