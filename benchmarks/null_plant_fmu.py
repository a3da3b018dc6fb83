"""A do-nothing FMI 2.0 plant: the plant FMU's variables and the project's adapter with no
plant behind them (the floor of a plant step through FMI, :mod:`benchmarks.fmu_calls`)."""
from __future__ import annotations

from fmu_common.fmi2_adapter import DescribedSlave
from fmu_common.slave_core import DefaultExperiment, SlaveCore
from fmu_plant.plant_behaviour import VARIABLES


class NullPlant(DescribedSlave, SlaveCore):
    """Outputs stay 0, every step is accepted."""

    author = "S-DMRAC project"
    description = "The plant's variables with nothing computed (a benchmark floor)"
    VARIABLES = VARIABLES
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=100.0, step_size=0.01)

    def do_step(self, current_time: float, step_size: float) -> bool:
        return True
