"""FMI 3.0 co-simulation FMU of the S-DMRAC controller (pythonfmu3 script).

The behaviour is :class:`fmu_controller.controller_behaviour.SDMRACControllerBehaviour`,
shared with the FMI 2.0 FMU (:mod:`fmu_controller.controller_fmu`); this
script only puts it on the FMI 3.0 adapter.  ``Fmi3Slave`` is listed for
pythonfmu3's class finder (see :mod:`fmu_common.fmi3_adapter`).
"""
from __future__ import annotations

from pythonfmu3 import Fmi3Slave

from fmu_common.fmi3_adapter import DescribedSlave3
from fmu_controller.controller_behaviour import SDMRACControllerBehaviour


class SDMRACController(DescribedSlave3, SDMRACControllerBehaviour, Fmi3Slave):
    """The adaptive controller as an FMI 3.0 slave."""
