"""Which sources an FMU runs: each build's Python code under a package name of its own.

pythonfmu and pythonfmu3 put an FMU's ``resources/`` folder first on
``sys.path`` at every instantiation and import the module named in
``resources/slavemodule.txt``; a module already in ``sys.modules`` is not
imported again.  Were the project's packages bundled under their own names
(``fmu_common``, ``fmu_controller``, ...), the first copy imported in a
process would serve every later FMU, whatever sources those were built from.
So the build (:mod:`cosim.private_code`) bundles them, and the pythonfmu(3)
package the FMU carries, inside one package named after the build's digest,
``_sdmrac_<12 hex digits>`` (:func:`private_name`), with their imports
rewritten to it: two FMUs share Python code only when they were built from
the same sources by the same builder.

:func:`attach` runs at every instantiation of a bundled FMU: it takes back
the ``sys.path`` entry that pythonfmu(3) added (so ``sys.path`` does not grow
with the instantiations and no later import finds this FMU's files) and
adds the instance's extracted folders to the private packages' ``__path__``,
so that a module imported on demand is found while any extraction of the FMU
exists (a host may delete the folder of an FMU it has freed and extract it
again elsewhere).  In the source tree it does nothing.  :func:`package_digest`
identifies a package's sources (what committed results record,
:func:`cosim.build.sources_digest`).
"""
from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

#: Every private package name starts with this prefix.
PRIVATE_PREFIX = "_sdmrac_"
#: The top-level package this module runs in: a private name in an FMU, ``fmu_common`` otherwise.
_TOP = __name__.partition(".")[0]


def private_name(build_digest: str) -> str:
    """The private package name of the FMU built with ``build_digest`` (hex)."""
    return PRIVATE_PREFIX + build_digest[:12]


#: The files whose contents make a package's behaviour: its Python and its C kernels' sources.
SOURCE_SUFFIXES = (".py", ".c", ".h")


def package_digest(directory: Path) -> str:
    """SHA-256 over the relative paths and contents of a package's source files
    (:data:`SOURCE_SUFFIXES`: a change to the controller's C kernel changes results too)."""
    h = hashlib.sha256()
    for f in sorted(p for p in Path(directory).rglob("*") if p.suffix in SOURCE_SUFFIXES
                    and p.is_file() and "__pycache__" not in p.parts):
        h.update(f.relative_to(directory).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def attach(resources: str | None) -> None:
    """Called at each instantiation with the FMU's ``resources`` folder (see the module docstring)."""
    if not resources or not _TOP.startswith(PRIVATE_PREFIX):
        return
    if resources in sys.path:
        sys.path.remove(resources)  # the first occurrence: the one pythonfmu(3) just inserted
    prefix = _TOP + "."
    for name, module in list(sys.modules.items()):
        if not (name == _TOP or name.startswith(prefix)) or not hasattr(module, "__path__"):
            continue
        path = module.__path__
        here = os.path.join(resources, *name.split("."))
        path[:] = [p for p in path if os.path.isdir(p)]  # a deleted extraction finds nothing
        if here not in path and os.path.isdir(here):
            path.append(here)
