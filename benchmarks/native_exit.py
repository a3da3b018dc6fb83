"""Exit crashes and memory errors of the FMUs in three hosts, over many short runs.

Each run is a fresh process that loads the controller FMU (``sdmrac``, 1 s of
simulated time, inputs from a CSV file), runs it, frees it and exits normally:

* ``fmusim``: the FMI project's simulator, with an empty environment;
* ``fmil``: ``tests/native/fmil_loop.c`` on FMI Library, the closed loop of all
  three FMUs, with an empty environment;
* ``fmpy``: a plain fmpy script (``fmpy.simulate_fmu``) that ends normally.

A run counts as a crash if its process ends on a signal (SIGABRT for
"corrupted double-linked list", SIGSEGV) or returns non-zero.  ``--before``
(FMI 2.0) runs the fmpy host on copies of the FMUs with pythonfmu's own binary put back
in place of the loader, for a side-by-side comparison (the native hosts
cannot load those at all).  ``--valgrind`` runs one fmusim and one fmpy run
under memcheck (``PYTHONMALLOC=malloc`` so that Python's allocator does not
hide or fake errors) and counts the invalid reads and writes whose stack
passes through the FMU's binaries.

    python benchmarks/native_exit.py --runs 500 --jobs 2 [--fmi 3] [--before] [--valgrind]

Needs the native hosts (``bash .ci/native-hosts``) and a C compiler.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from cosim.build import build_all  # noqa: E402
from cosim.native_loader import WRAPPED_NAME  # noqa: E402
from tests import native_hosts  # noqa: E402

FMPY_SCRIPT = """
import sys, numpy as np, fmpy
t = np.arange(101) * 0.01
u = np.zeros(101, dtype=[("time", "f8"), ("phi", "f8"), ("p", "f8"), ("r", "f8")])
u["time"], u["phi"], u["p"], u["r"] = t, 0.3 * np.sin(t), 0.3 * np.cos(t), 1.0
result = fmpy.simulate_fmu(sys.argv[1], stop_time=1.0, output_interval=0.01, input=u,
                           start_values={"mode": "sdmrac"})
print(len(result))
"""


def controller_inputs(path: Path) -> Path:
    t = np.arange(101) * 0.01
    table = np.zeros(101, dtype=[("time", "f8"), ("phi", "f8"), ("p", "f8"), ("r", "f8")])
    table["time"], table["phi"], table["p"], table["r"] = t, 0.3 * np.sin(t), 0.3 * np.cos(t), 1.0
    return native_hosts.write_csv(path, table)


def with_pythonfmu_binary(fmu: Path, dest: Path) -> Path:
    """A copy of ``fmu`` with pythonfmu's binary back in the loader's place (the old FMUs)."""
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as dst:
        names = src.namelist()
        loader = next(n for n in names if n.startswith("binaries/linux64/") and n.endswith(".so")
                      and not n.endswith(WRAPPED_NAME))
        for info in src.infolist():
            if info.filename == loader:
                continue
            data = src.read(info)
            if info.filename.endswith(WRAPPED_NAME):
                info.filename = loader
            dst.writestr(info, data)
    return dest


def outcome(proc: subprocess.CompletedProcess) -> str:
    if proc.returncode < 0:
        return f"signal {-proc.returncode}"
    if proc.returncode in (134, 139):  # a shell's report of SIGABRT, SIGSEGV
        return f"exit {proc.returncode}"
    return "ok" if proc.returncode == 0 else f"exit {proc.returncode}"


def commands(fmus: dict[str, Path], work: Path, loop_exe: Path) -> dict[str, tuple[list[str], dict]]:
    inputs = controller_inputs(work / "in.csv")
    fmusim = [str(native_hosts.fmusim()), "--interface-type", "cs", "--stop-time", "1",
              "--output-interval", "0.01", "--start-value", "mode", "sdmrac", "--input-file",
              str(inputs), "--output-file", os.devnull, str(fmus["controller"])]
    fmil = [str(loop_exe), os.devnull, "1", "0.01", str(fmus["command"]), str(fmus["controller"]),
            str(fmus["plant"]), "command.scenario=paper", "controller.mode=sdmrac"]
    fmpy = [sys.executable, "-c", FMPY_SCRIPT, str(fmus["controller"])]
    python_env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    return {"fmusim": (fmusim, {}), "fmil": (fmil, {}), "fmpy": (fmpy, python_env)}


def repeat(cmd: list[str], env: dict, runs: int, jobs: int) -> tuple[Counter, float]:
    started = time.perf_counter()
    with ThreadPoolExecutor(jobs) as pool:
        results = list(pool.map(lambda _: outcome(subprocess.run(cmd, env=env, capture_output=True)),
                                range(runs)))
    return Counter(results), time.perf_counter() - started


def memcheck(cmd: list[str], env: dict, binaries: tuple[str, ...]) -> tuple[int, int]:
    """(invalid accesses in the FMU's code, all invalid accesses) of one run under memcheck.

    An access is in the FMU's code when one of its three innermost frames is in one of
    ``binaries``; the others seen are glibc's loader reading past strings with SSE, which
    memcheck reports during every dlopen of an extension module.
    """
    log = Path(tempfile.mkstemp(prefix="memcheck-", suffix=".log")[1])
    subprocess.run(["valgrind", "--tool=memcheck", f"--log-file={log}", "--num-callers=40", *cmd],
                   env={**env, "PYTHONMALLOC": "malloc"}, capture_output=True)
    blocks = re.split(r"\n==\d+== \n", log.read_text())
    log.unlink()
    invalid = [b for b in blocks if re.search(r"Invalid (read|write|free)", b)]
    frames = [re.findall(r"(?:at|by) 0x[0-9A-F]+: .*", b)[:3] for b in invalid]
    ours = [f for f in frames if any(name in line for line in f for name in binaries)]
    return len(ours), len(invalid)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--hosts", default="fmusim,fmil,fmpy")
    parser.add_argument("--fmi", type=int, choices=(2, 3), default=2, help="FMI version of the FMUs")
    parser.add_argument("--before", action="store_true", help="also the fmpy host on pythonfmu's own binary")
    parser.add_argument("--valgrind", action="store_true")
    args = parser.parse_args()
    why = native_hosts.missing()
    if why:
        print(f"native_exit: {why}", file=sys.stderr)
        return 2
    work = Path(tempfile.mkdtemp(prefix="native-exit-"))
    try:
        fmus = build_all(work / "fmus", fmi_version=args.fmi)
        loop_exe = native_hosts.compile_fmil_loop(work)
        cmds = commands(fmus, work, loop_exe)
        if args.before and args.fmi == 2:
            old = {role: with_pythonfmu_binary(path, work / f"old-{path.name}") for role, path in fmus.items()}
            cmds["fmpy, pythonfmu's binary"] = commands(old, work, loop_exe)["fmpy"]
        print(f"{'host':28} {'runs':>5} {'crashes':>8} {'wall [s]':>9}  outcomes")
        for name, (cmd, env) in cmds.items():
            if name.split(",")[0] not in args.hosts.split(","):
                continue
            counts, wall = repeat(cmd, env, args.runs, args.jobs)
            crashes = sum(n for o, n in counts.items() if o != "ok")
            print(f"{name:28} {args.runs:5d} {crashes:8d} {wall:9.1f}  {dict(counts)}", flush=True)
        if args.valgrind:
            binaries = ("SDMRACController.so", WRAPPED_NAME, "fmu_loader.c")
            for name in [n for n in cmds if n != "fmil"]:
                ours, invalid = memcheck(*cmds[name], binaries)
                print(f"valgrind {name}: {ours} invalid reads/writes/frees in the FMU's code "
                      f"({invalid} in all)", flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
