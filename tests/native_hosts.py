"""The native (C/C++) FMI hosts of the tests: fmusim, a loop host of our own on FMI Library,
the FMI Compliance Checker and OMSimulator.

Their sources are not part of this project: ``bash .ci/native-hosts`` builds
fmusim and FMI Library from a folder of their sources (by default
``../shared/native-hosts`` beside the checkout) into
:data:`DEFAULT_PREFIX`, or ``$SDMRAC_NATIVE_HOSTS`` if set.  Tests that need
them skip with the reason when they are not built, unless
``SDMRAC_REQUIRE_NATIVE_HOSTS=1`` (set by CI), which turns the skip into a
failure.  ``tests/native/fmil_loop.c`` is compiled here against FMI Library.
"""
from __future__ import annotations

import os
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_PREFIX = Path.home() / ".cache" / "native-fmi-hosts"
FMIL_LOOP_SOURCE = ROOT / "tests" / "native" / "fmil_loop.c"
FMIL_PROBE_SOURCE = ROOT / "tests" / "native" / "fmil_probe.c"


def prefix() -> Path:
    return Path(os.environ.get("SDMRAC_NATIVE_HOSTS", DEFAULT_PREFIX))


def missing() -> str | None:
    """Why the native hosts cannot be used here, or None."""
    p = prefix()
    if (p / "bin" / "fmusim").is_file() and (p / "lib" / "libfmilib_shared.so").is_file():
        return None
    sources = ROOT.parent / "shared" / "native-hosts"
    how = ("run 'bash .ci/native-hosts' to build them" if sources.is_dir() else
           "their sources (the folder shared/native-hosts beside this checkout) are not here; "
           "build fmusim and FMI Library into it to run these tests")
    return f"native FMI hosts not found in {p} (set SDMRAC_NATIVE_HOSTS): {how}"


def require() -> None:
    """Skip the calling test if the hosts are missing (fail instead where CI requires them)."""
    why = missing()
    if why is None:
        return
    if os.environ.get("SDMRAC_REQUIRE_NATIVE_HOSTS") == "1":
        pytest.fail(why)
    pytest.skip(why)


def fmusim() -> Path:
    return prefix() / "bin" / "fmusim"


def fmucheck() -> Path:
    """The FMI Compliance Checker (FMI 1.0 and 2.0), built with the other hosts."""
    return prefix() / "bin" / "fmuCheck.linux64"


def require_checker() -> None:
    """:func:`require`, and the Compliance Checker too (a build of the hosts from before it was
    added has none: rebuilding them adds it)."""
    require()
    if not fmucheck().is_file():
        why = (f"the FMI Compliance Checker is not in {fmucheck().parent}: rebuild the native "
               f"hosts ('bash .ci/native-hosts' after removing {prefix()})")
        if os.environ.get("SDMRAC_REQUIRE_NATIVE_HOSTS") == "1":
            pytest.fail(why)
        pytest.skip(why)


def omsimulator() -> Path:
    """OpenModelica's OMSimulator (command line and Lua scripts), built with the other hosts."""
    return prefix() / "bin" / "OMSimulator"


def require_omsimulator() -> None:
    """Skip the calling test if OMSimulator is not built (fail instead where CI requires it)."""
    if omsimulator().is_file():
        return
    why = (f"OMSimulator is not in {omsimulator().parent}: build it with 'bash .ci/native-hosts' "
           f"(it adds OMSimulator to a prefix that has the other hosts)")
    if os.environ.get("SDMRAC_REQUIRE_NATIVE_HOSTS") == "1":
        pytest.fail(why)
    pytest.skip(why)


#: The Compliance Checker's summary per FMU, printed at the end of the test session (conftest).
CHECKER_SUMMARIES: list[str] = []


def compile_fmil_loop(out_dir: Path) -> Path:
    """``tests/native/fmil_loop.c`` compiled against FMI Library into ``out_dir``."""
    return compile_fmil_host(FMIL_LOOP_SOURCE, out_dir)


def compile_fmil_probe(out_dir: Path) -> Path:
    """``tests/native/fmil_probe.c`` (one FMU, call by call) compiled into ``out_dir``."""
    return compile_fmil_host(FMIL_PROBE_SOURCE, out_dir)


def compile_fmil_host(source: Path, out_dir: Path) -> Path:
    """A host program ``source`` compiled against FMI Library into ``out_dir``."""
    cc = shutil.which(os.environ.get("CC") or "cc")
    if cc is None:
        pytest.skip("no C compiler (cc) to build the FMI Library host")
    exe = out_dir / source.stem
    lib = prefix() / "lib"
    done = subprocess.run([cc, "-O2", "-w", "-o", str(exe), str(source),
                           f"-I{prefix() / 'include'}", f"-L{lib}", "-lfmilib_shared",
                           f"-Wl,-rpath,{lib}", "-ldl"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return exe


def clean_env(**variables: str) -> dict[str, str]:
    """An environment with nothing from this process (no PATH, PYTHONHOME, LD_PRELOAD, ...) but
    its OpenBLAS settings: ``OPENBLAS_CORETYPE`` picks the BLAS kernels, and kernels for
    another CPU type (AVX-512 against AVX2, say) round the refit's least squares at a swap-in
    differently in the last bits, so the host's run would differ from this process's by
    1e-7 after the first round for a reason that is not the host's."""
    blas = {k: v for k, v in os.environ.items() if k.startswith("OPENBLAS_")}
    return {**blas, **variables}


def read_csv(path: Path) -> np.ndarray:
    """A CSV with a header line, as a structured array with the header's names."""
    return np.genfromtxt(path, delimiter=",", names=True, deletechars="", dtype=float)


def write_csv(path: Path, table: np.ndarray) -> Path:
    """``table`` as CSV with every float written exactly (``repr``)."""
    lines = [",".join(table.dtype.names)]
    lines += [",".join(repr(float(x)) for x in row) for row in table]
    path.write_text("\n".join(lines) + "\n")
    return path


@dataclass
class ProbeCall:
    """One command of an ``fmil_probe`` script: its status (or status counts) and its messages."""

    command: str
    status: str
    logs: list[str] = field(default_factory=list)
    values: list[str] = field(default_factory=list)  # what a get printed


def run_probe(probe: Path, fmu: Path, commands: list[str], timeout: float = 300) -> list[ProbeCall]:
    """Run ``commands`` (the lines of an ``fmil_probe`` script) on ``fmu`` in an empty
    environment; one :class:`ProbeCall` per command, with the FMU's messages logged during it."""
    done = subprocess.run([str(probe), str(fmu)], input="\n".join(commands) + "\n", env=clean_env(),
                          capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr
    calls, logs, values = [], [], []
    for line in done.stdout.splitlines():
        if line.startswith("log: "):
            logs.append(line[5:])
        elif line.startswith("value "):
            values.append(line.split(" ", 2)[2])
        elif " -> " in line:
            command, _, status = line.rpartition(" -> ")
            calls.append(ProbeCall(command, status, logs, values))
            logs, values = [], []
    assert [c.command for c in calls] == commands, done.stdout[-2000:]
    return calls
