"""FMI 2.0 co-simulation FMU of the S-DMRAC controller (pythonfmu script).

The behaviour is :class:`fmu_controller.controller_behaviour.SDMRACControllerBehaviour`,
shared with the FMI 3.0 FMU (:mod:`fmu_controller.controller_fmu3`); this
script only puts it on the FMI 2.0 adapter.
"""
from __future__ import annotations

from fmu_common.fmi2_adapter import DescribedSlave
from fmu_controller.controller_behaviour import SDMRACControllerBehaviour


class SDMRACController(DescribedSlave, SDMRACControllerBehaviour):
    """The adaptive controller as an FMI 2.0 slave."""
