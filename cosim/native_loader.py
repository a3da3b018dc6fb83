"""Give a pythonfmu FMU a Linux binary that native FMI hosts can load (``native/fmu_loader.c``).

pythonfmu's ``linux64`` (pythonfmu3's ``x86_64-linux``) binary links no
libpython, so only a host that already runs Python can load it, and its
teardown corrupts the heap at process exit.  :func:`install_loader` compiles
the loader of ``native/fmu_loader.c`` for the FMU's FMI version, puts it in
the FMU under the binary's name (the model identifier), keeps pythonfmu's
binary beside it as ``libpythonfmu-export.so``, and records the interpreter
that builds the FMU in ``resources/python-interpreter.txt`` as the default
Python for native hosts, and the FMU's GUID in ``resources/instantiation-token.txt``
(the loader refuses another).  The loader's docstring says how it finds and
starts Python.  Windows binaries are left as pythonfmu built them.

It needs a C compiler (``$CC``, else ``cc``) and the FMI headers that fmpy
ships; :func:`loader_unavailable` says why it cannot be built here, if so.
"""
from __future__ import annotations

import hashlib
import os
import platform
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import fmpy

from fmu_common.errors import SdmracError
from fmu_common.host_protocol import START_TIME_VR
from fmu_controller.kernel_build import compiler, run_compiler  # the project's one C compiler

SOURCE = Path(__file__).resolve().parent / "native" / "fmu_loader.c"
#: Everything the loader is compiled from: fmu_loader.c includes the FMI version's functions.
SOURCES = (SOURCE, SOURCE.with_name("fmi2_functions.c"), SOURCE.with_name("fmi3_functions.c"))
#: pythonfmu's own binary, kept beside the loader under this name.
WRAPPED_NAME = "libpythonfmu-export.so"
#: The interpreter that built the FMU, one line, read by the loader.
INTERPRETER_FILE = "python-interpreter.txt"
#: The FMU's GUID (FMI 3.0: instantiationToken), one line: the loader refuses any other.
TOKEN_FILE = "instantiation-token.txt"
#: The environment variable that points a native host's FMU at a Python.
PYTHON_VARIABLE = "SDMRAC_FMU_PYTHON"
#: Binaries folder of the loader, by FMI major version.
PLATFORM_FOLDER = {2: "linux64", 3: "x86_64-linux"}
_HEADERS = Path(fmpy.__file__).resolve().parent / "c-code"
_FLAGS = ("-std=c11", "-O2", "-Wall", "-Wextra", "-Wno-format-truncation", "-shared", "-fPIC",
          "-fvisibility=hidden", "-Wl,-z,defs")


class LoaderError(SdmracError, RuntimeError):
    """The loader could not be compiled or does not fit the FMU's binary."""


def loader_unavailable() -> str | None:
    """Why the loader cannot be built on this machine, or None if it can."""
    if sys.platform != "linux" or platform.machine() != "x86_64":
        return f"the native loader is built for x86-64 Linux only (this is {sys.platform} {platform.machine()})"
    if compiler() is None:
        return "no C compiler found (set CC or install gcc)"
    return None


def recorded_interpreter(executable: str = sys.executable) -> str:
    """The Python an FMU records for native hosts: ``executable`` with the symbolic links
    inside its own folder followed (a venv's ``python`` -> ``python3``), so ``python -m``
    and a console script (``#!.../python3``) build the same FMU; a link that leaves the folder
    is kept, since a venv's interpreter finds its ``pyvenv.cfg`` beside the link."""
    path = Path(executable)
    for _ in range(8):  # a link cycle is a broken venv; stop rather than loop
        if not path.is_symlink():
            break
        target = Path(os.readlink(path))
        following = target if target.is_absolute() else path.parent / target
        if following.parent != path.parent:
            break
        path = following
    return str(path)


def loader_digest(interpreter: str | None = None) -> str:
    """What a build of the loader depends on: its source, the compiler and the recorded Python."""
    h = hashlib.sha256()
    for source in SOURCES:
        h.update(source.read_bytes())
    interpreter = interpreter or recorded_interpreter()
    h.update(f"{compiler()}\n{_FLAGS}\n{START_TIME_VR}\n{interpreter}\n".encode())
    return h.hexdigest()


def compile_loader(fmi_version: int, out: Path) -> Path:
    """Compile the loader for FMI ``fmi_version`` (2 or 3) into ``out``."""
    why = loader_unavailable()
    if why:
        raise LoaderError(why)
    cmd = [compiler(), *_FLAGS, f"-DFMI_MAJOR={fmi_version}", f"-DSTART_TIME_VR={START_TIME_VR}u",
           f"-I{_HEADERS}", "-o", str(out), str(SOURCE), "-ldl", "-lpthread"]
    run_compiler(cmd, LoaderError, f"failed on {SOURCE.name}", "set CC to a working C compiler")
    return out


def exported_functions(library: Path) -> set[str]:
    """The ``fmi*`` functions a shared library exports (``nm -D``, from the compiler's binutils)."""
    done = subprocess.run(["nm", "-D", "--defined-only", str(library)], capture_output=True, text=True)
    if done.returncode != 0:
        raise LoaderError(f"nm cannot read {library.name}: {done.stderr.strip()}")
    return {fields[2] for fields in map(str.split, done.stdout.splitlines())
            if len(fields) == 3 and fields[1] == "T" and fields[2].startswith("fmi")}


def install_loader(fmu: Path, fmi_version: int, interpreter: str | None = None) -> None:
    """Rewrite ``fmu`` in place: the loader as its Linux binary, pythonfmu's binary beside it.

    Raises :class:`LoaderError` if the loader cannot be built or does not export every FMI
    function that pythonfmu's binary exports.
    """
    folder = f"binaries/{PLATFORM_FOLDER[fmi_version]}/"
    with zipfile.ZipFile(fmu) as z:
        entries = [(info, z.read(info)) for info in z.infolist()]
    binaries = [info.filename for info, _ in entries
                if info.filename.startswith(folder) and info.filename.endswith(".so")]
    if len(binaries) != 1:
        raise LoaderError(f"{fmu.name}: expected one binary in {folder}, found {binaries}")
    binary = binaries[0]
    with tempfile.TemporaryDirectory(prefix="sdmrac-loader-") as tmp:
        loader = compile_loader(fmi_version, Path(tmp) / "loader.so")
        original = Path(tmp) / WRAPPED_NAME
        original.write_bytes(next(data for info, data in entries if info.filename == binary))
        missing = exported_functions(original) - exported_functions(loader)
        if missing:
            raise LoaderError(f"the loader does not forward {sorted(missing)} of {fmu.name}'s binary")
        replaced = {binary: loader.read_bytes(), folder + WRAPPED_NAME: original.read_bytes(),
                    f"resources/{INTERPRETER_FILE}":
                        f"{interpreter or recorded_interpreter()}\n".encode(),
                    f"resources/{TOKEN_FILE}": f"{_token(entries)}\n".encode()}
        rewritten = Path(tmp) / fmu.name
        with zipfile.ZipFile(rewritten, "w", zipfile.ZIP_DEFLATED) as z:
            for info, data in entries:
                if info.filename not in replaced:
                    z.writestr(info, data)
            for name, data in replaced.items():
                info = zipfile.ZipInfo(name, date_time=entries[0][0].date_time)
                info.external_attr = 0o755 << 16 if name.endswith(".so") else 0o644 << 16
                info.compress_type = zipfile.ZIP_DEFLATED
                z.writestr(info, data)
        os.replace(rewritten, fmu)


def _token(entries) -> str:
    """The GUID (FMI 2.0) or instantiationToken (FMI 3.0) of the FMU's modelDescription.xml."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(next(data for info, data in entries if info.filename == "modelDescription.xml"))
    return root.get("guid") or root.get("instantiationToken") or ""
