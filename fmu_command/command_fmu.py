"""FMI 2.0 co-simulation FMU of a scenario's reference command (pythonfmu script).

The behaviour is :class:`fmu_command.command_behaviour.ScenarioCommandBehaviour`,
shared with the FMI 3.0 FMU (:mod:`fmu_command.command_fmu3`); this script
only puts it on the FMI 2.0 adapter.
"""
from __future__ import annotations

from fmu_command.command_behaviour import ScenarioCommandBehaviour
from fmu_common.fmi2_adapter import DescribedSlave


class ScenarioCommand(DescribedSlave, ScenarioCommandBehaviour):
    """The scenario command r(t) as an FMI 2.0 slave."""
