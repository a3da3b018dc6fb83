"""A regression guard on speed that a slow or busy machine cannot fool: a ratio to a floor
timed in the same process, interleaved, with a generous margin (figures: docs/performance.md).

Absolute times vary 4x between machines and with load; a ratio of two medians of short
samples measured side by side does not, much.  The guard alternates blocks of the measured
work and of its floor (:mod:`benchmarks.bench_floor`) and takes the median of the blocks'
ratios.  Measured: 1.72-1.78x here, 2.78-3.06x for the FMUs of 47cdbf7 (load 6).
"""
from __future__ import annotations

import numpy as np

from benchmarks.bench_floor import step_floor
from cosim.master import CoSimulation
from cosim.system import CONNECTIONS
from fmu_controller import blas_threads
from fmu_controller.config import ControllerConfig

#: The controller step through FMI against the float32 numpy floor (the issue's goal).
STEP_RATIO_LIMIT = 2.5
BLOCKS = 3


def _controller_step_us(fmus) -> float:
    """Median [us] of inputs set + doStep + outputs read of the controller, S-DMRAC defaults,
    over 300 steps of the paper loop without a training round."""
    sim = CoSimulation({"controller": fmus["controller"], "plant": fmus["plant"]},
                       connections=CONNECTIONS, sources={"command.r": lambda t: 0.0},
                       parameters={"controller": {"mode": "sdmrac", "train_interval": 1e6}},
                       order=["controller", "plant"], logging_on=False)
    t = sim.run(3.0, 0.01).timings
    return float(np.median(t["exchange.controller"][:-1] + t["doStep.controller"]) * 1e6)


def test_a_controller_step_through_fmi_stays_near_its_numpy_floor(fmus):
    config = ControllerConfig()
    widths = (2, *config.hidden_layers(), config.features)
    ratios = []
    for _ in range(BLOCKS):
        blas_threads.enter()  # the floor as the FMU computes: one BLAS thread
        try:
            floor = step_floor(widths, config.mc_samples, config.training_precision, repeats=500)
        finally:
            blas_threads.leave()
        ratios.append(_controller_step_us(fmus) / (floor * 1e6))
    ratio = float(np.median(ratios))
    assert ratio < STEP_RATIO_LIMIT, f"controller step = {ratio:.2f}x its floor (blocks {ratios})"
