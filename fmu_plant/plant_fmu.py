"""FMI 2.0 co-simulation FMU of the wing-rock plant (pythonfmu script).

The behaviour is :class:`fmu_plant.plant_behaviour.WingRockPlantBehaviour`,
shared with the FMI 3.0 FMU (:mod:`fmu_plant.plant_fmu3`); this script only
puts it on the FMI 2.0 adapter.
"""
from __future__ import annotations

from fmu_common.fmi2_adapter import DescribedSlave
from fmu_plant.plant_behaviour import WingRockPlantBehaviour


class WingRockPlant(DescribedSlave, WingRockPlantBehaviour):
    """The wing-rock plant as an FMI 2.0 slave."""
