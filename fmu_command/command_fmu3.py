"""FMI 3.0 co-simulation FMU of a scenario's reference command (pythonfmu3 script).

The behaviour is :class:`fmu_command.command_behaviour.ScenarioCommandBehaviour`,
shared with the FMI 2.0 FMU (:mod:`fmu_command.command_fmu`); this script
only puts it on the FMI 3.0 adapter.  ``Fmi3Slave`` is listed for
pythonfmu3's class finder (see :mod:`fmu_common.fmi3_adapter`).
"""
from __future__ import annotations

from pythonfmu3 import Fmi3Slave

from fmu_command.command_behaviour import ScenarioCommandBehaviour
from fmu_common.fmi3_adapter import DescribedSlave3


class ScenarioCommand(DescribedSlave3, ScenarioCommandBehaviour, Fmi3Slave):
    """The scenario command r(t) as an FMI 3.0 slave."""
