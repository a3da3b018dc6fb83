"""The controller's standard normals against numpy's ziggurat, in one process.

Per normal [ns], median of ``--repeat`` timings of ``--calls`` calls each, for the control
step's size (``ceil(N / 2) x 310 = 1550`` float32 normals, call overhead included) and for
a training step's (``100 x 310`` float32 and float64): ``Generator.standard_normal`` (the
ziggurat), :class:`fmu_controller.normals.StandardNormals` in C and its numpy reference.

    python benchmarks/normals.py [--repeat 7]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from fmu_controller.normals import StandardNormals  # noqa: E402


def per_normal_ns(func, out: np.ndarray, calls: int, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(calls):
            func(out)
        times.append((time.perf_counter() - start) / calls / out.size * 1e9)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--calls", type=int, default=2000)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    normals = StandardNormals(rng)
    if not normals.compiled:
        sys.exit("the C kernel is not available here (or SDMRAC_KERNEL=numpy is set)")
    print(f"ns per normal, median of {args.repeat}; load average {os.getloadavg()[0]:.1f}")
    print("size | dtype | ziggurat | C Box-Muller | numpy reference | ziggurat / C")
    for size, dtype, calls in ((1550, np.float32, args.calls), (31000, np.float32, args.calls // 10),
                               (31000, np.float64, args.calls // 10)):
        out = np.empty(size, dtype)
        zig = per_normal_ns(lambda o: rng.standard_normal(out=o, dtype=dtype), out, calls,
                            args.repeat)
        c = per_normal_ns(normals.fill, out, calls, args.repeat)
        ref = per_normal_ns(normals.reference, out, calls, args.repeat)
        print(f"{size} | {np.dtype(dtype).name} | {zig:.2f} | {c:.2f} | {ref:.2f} | {zig / c:.2f}x")


if __name__ == "__main__":
    main()
