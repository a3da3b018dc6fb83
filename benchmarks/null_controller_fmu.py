"""A do-nothing FMI 2.0 controller: the controller FMU's variables and the project's adapter
(getters, setters, checks, host protocol) with no controller behind them.

The floor of a controller step through FMI (:mod:`benchmarks.fmu_floor`): pythonfmu, ctypes
and the adapter's per-call Python, which every mode of the real controller pays as well.
"""
from __future__ import annotations

from fmu_common.fmi2_adapter import DescribedSlave, keep_namespace
from fmu_common.slave_core import DefaultExperiment, SlaveCore
from fmu_controller.controller_behaviour import VARIABLES


class NullController(DescribedSlave, SlaveCore):
    """Outputs stay 0, every step is accepted."""

    author = "S-DMRAC project"
    description = "The controller's variables with nothing computed (a benchmark floor)"
    VARIABLES = VARIABLES
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=100.0, step_size=0.01)

    def do_step(self, current_time: float, step_size: float) -> bool:
        return True


keep_namespace(globals())  # pythonfmu 0.7.0 releases one reference per instantiation
