"""Memory per instantiate/free cycle of each FMU, FMI 2.0 and 3.0, and the growth of ``sys.path``.

Each FMU runs in a fresh Python process of its own: extracted and loaded with
fmpy once, then ``CYCLES`` times instantiated and freed (``fmi2Instantiate`` /
``fmi3InstantiateCoSimulation``, then ``fmi*FreeInstance``; with ``--unload``
the binary is also unloaded and loaded again each time, as fmpy's
``freeInstance`` does).  After every ``SAMPLE_EVERY`` cycles Python's cycle
collector runs (an instance's variables hold getters that refer to it, so
Python frees it in its next collection rather than at the free call;
collecting leaves only what is never reclaimed), and the resident set size
(``/proc/self/statm``) and the number of objects the collector tracks are
read.  The growth per cycle is the least-squares slope of RSS over the
cycles after the first ``WARM_UP`` fraction (the first instantiation imports
the FMU's code, and the allocator's pools fill during the first cycles); the
objects per cycle are counted over the same cycles.  Also given:
``sys.path``'s length before the first and after the last cycle.  Not a test
(``tests/test_instantiate_cycles.py`` asserts on its figures).

    python benchmarks/instantiate_cycles.py [--cycles 200] [--unload] [--build-dir build/fmus] [--json]
"""
from __future__ import annotations

import argparse
import gc
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: The fraction of the cycles left out of the slope.
WARM_UP = 0.5
#: Cycles between two collections and readings (a collection takes longer than a cycle).
SAMPLE_EVERY = 10


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096


def cycle(fmu: str, cycles: int, unload: bool) -> dict:
    """Run the cycles in this process; the figures of the module docstring."""
    import fmpy
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave

    md = fmpy.read_model_description(fmu)
    folder = fmpy.extract(fmu)
    slave_class = FMU3Slave if md.fmiVersion == "3.0" else FMU2Slave
    path_before = len(sys.path)
    samples = []  # (cycles done, RSS, objects tracked)
    slave = None
    for i in range(cycles):
        if slave is None or unload:
            slave = slave_class(guid=md.guid, unzipDirectory=folder, instanceName=f"cycle{i}",
                                modelIdentifier=md.coSimulation.modelIdentifier)
        slave.instantiate()
        if unload:
            slave.freeInstance()
        else:
            (slave.fmi3FreeInstance if md.fmiVersion == "3.0" else slave.fmi2FreeInstance)(slave.component)
        if (i + 1) % SAMPLE_EVERY == 0:
            gc.collect()
            samples.append((i + 1, _rss_bytes(), len(gc.get_objects())))
    measured = [s for s in samples if s[0] > cycles * WARM_UP]
    xs, ys = [s[0] for s in measured], [s[1] for s in measured]
    mean_x, mean_y = sum(xs) / len(xs), sum(ys) / len(ys)
    slope = (sum((x - mean_x) * (y - mean_y) for x, y in zip(xs, ys))
             / sum((x - mean_x) ** 2 for x in xs))
    first, last = measured[0], measured[-1]
    return {"fmu": Path(fmu).name, "cycles": cycles, "bytes_per_cycle": slope,
            "rss_growth_after_warm_up": last[1] - first[1],
            "objects_per_cycle": (last[2] - first[2]) / (last[0] - first[0]),
            "sys_path_before": path_before, "sys_path_after": len(sys.path)}


def measure(fmu: Path, cycles: int, unload: bool = False) -> dict:
    """:func:`cycle` in a fresh process (``PYTHONPATH`` as given to this one)."""
    done = subprocess.run([sys.executable, __file__, "--child", str(fmu), "--cycles", str(cycles),
                           *(["--unload"] if unload else [])],
                          capture_output=True, text=True, timeout=1800)
    if done.returncode != 0:
        raise RuntimeError(f"{fmu.name}: the cycles failed (exit code {done.returncode}): "
                           f"{done.stderr.strip()[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cycles", type=int, default=200)
    parser.add_argument("--build-dir", type=Path, default=None)
    parser.add_argument("--json", action="store_true", help="one JSON line per FMU")
    parser.add_argument("--unload", action="store_true",
                        help="unload the binary at each free, as fmpy's freeInstance does")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(cycle(args.child, args.cycles, args.unload)))
        return
    sys.path.insert(0, str(ROOT))
    from cosim.build import DEFAULT_BUILD_DIR, build_all

    build_dir = args.build_dir or ROOT / DEFAULT_BUILD_DIR
    fmus = [*build_all(build_dir).values(), *build_all(build_dir, fmi_version=3).values()]
    if not args.json:
        print(f"{args.cycles} instantiate/free cycles per FMU; growth over the last "
              f"{1 - WARM_UP:.0%}{', binary unloaded at each free' if args.unload else ''}\n"
              f"{'FMU':<28} {'bytes/cycle':>12} {'objects/cycle':>14} {'sys.path before/after':>22}")
    for fmu in fmus:
        r = measure(fmu, args.cycles, args.unload)
        if args.json:
            print(json.dumps(r))
        else:
            print(f"{r['fmu']:<28} {r['bytes_per_cycle']:>12.0f} {r['objects_per_cycle']:>14.1f} "
                  f"{r['sys_path_before']:>11}/{r['sys_path_after']}")


if __name__ == "__main__":
    main()
