"""FMI 3.0 co-simulation FMU of the wing-rock plant (pythonfmu3 script).

The behaviour is :class:`fmu_plant.plant_behaviour.WingRockPlantBehaviour`,
shared with the FMI 2.0 FMU (:mod:`fmu_plant.plant_fmu`); this script only
puts it on the FMI 3.0 adapter.  ``Fmi3Slave`` is listed for pythonfmu3's
class finder (see :mod:`fmu_common.fmi3_adapter`).
"""
from __future__ import annotations

from pythonfmu3 import Fmi3Slave

from fmu_common.fmi3_adapter import DescribedSlave3
from fmu_plant.plant_behaviour import WingRockPlantBehaviour


class WingRockPlant(DescribedSlave3, WingRockPlantBehaviour, Fmi3Slave):
    """The wing-rock plant as an FMI 3.0 slave."""
