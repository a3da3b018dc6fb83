"""The command FMU's behaviour, for FMI 2.0 and FMI 3.0 alike (no pythonfmu import).

The output ``r`` [rad] is ``Scenario.command(t - scenario_start)`` of the
scenario chosen by the Integer parameter ``scenario`` (the code of its name,
:data:`SCENARIO`; every FMI host can set an Integer) -- the same definition the
master feeds from its ``command.r`` source, so a system with this FMU in place
of the source computes the same numbers.  ``scenario_start`` [s] (default 0)
moves the scenario on the host's time axis: a run that starts at
``t_0 = 100 s`` with ``scenario_start = 100`` plays the scenario as a run from
0 does.  In initialization mode ``r`` follows ``scenario`` and ``scenario_start``;
after initialisation ``r`` is ``r(t_0)`` with ``t_0`` the host's
start time; after ``doStep(t_k, h)`` it is ``r(t_k + h)``.

The FMU's clock :attr:`~fmu_common.slave_core.SlaveCore.time` is the host's
(:mod:`fmu_common.host_protocol`): the start time, then the end of each
accepted step, taken from the communication point the host passes and never
accumulated inside the FMU, so it cannot drift from the host's clock; a host
whose own clock is a floating-point sum (ecos) or a product ``t_0 + k h``
(this project's master) lands within rounding of the switching times, which
:meth:`Scenario.command` matches with a relative tolerance.  In FMI 3.0 the
same clock is the independent variable ``time``.

``r`` depends on time only (no inputs, no direct feedthrough), so its value
at a communication point does not depend on where the FMU is in a master's
stepping order -- as long as the master reads it after the FMU has stepped to
that point (see docs/fmu-reference.md for stepping orders that advance the FMU before
its consumer within one step).

The FMU scripts combine :class:`ScenarioCommandBehaviour` with an FMI
adapter: :mod:`fmu_command.command_fmu` (FMI 2.0) and
:mod:`fmu_command.command_fmu3` (FMI 3.0).
"""
from __future__ import annotations

from fmu_common.scenarios import SCENARIOS
from fmu_common.slave_core import DefaultExperiment, SlaveCore
from fmu_common.variables import Variable

#: Largest communication step the FMU accepts [s].
MAX_COMMUNICATION_STEP = 1000.0

VARIABLES: tuple[Variable, ...] = (
    Variable("r", "Real", "output", "Reference command r(t) of the chosen scenario for the "
             "roll angle", unit="rad"),
    Variable("scenario", "Integer", "parameter", "Scenario whose command r(t) is produced: "
             + "; ".join(f"{s.name}: {s.description}" for s in SCENARIOS.values())
             + ". Codes: " + ", ".join(f"{code} = {name}" for code, name in enumerate(SCENARIOS)),
             start=list(SCENARIOS).index("paper"), min=0, max=len(SCENARIOS) - 1,
             choices=tuple(SCENARIOS)),
    Variable("scenario_start", "Real", "parameter", "Time at which the scenario begins: "
             "r(t) = r_scenario(t - scenario_start)", start=0.0, unit="s", min=-1e12, max=1e12),
)

#: The ``scenario`` parameter: its codes are the positions of the names in ``SCENARIOS``.
SCENARIO = VARIABLES[1]


class ScenarioCommandBehaviour(SlaveCore):
    """Piecewise-constant reference command r(t) of a named scenario."""

    author = "S-DMRAC project"
    description = f"Reference command r(t) of a named S-DMRAC scenario ({', '.join(SCENARIOS)})"
    VARIABLES = VARIABLES
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=100.0, step_size=0.01)

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        #: ``(type, code, scenario)`` of the last ``scenario`` value looked up (``None``: a bad
        #: code): the code is checked once, not at every output refresh.
        self._scenario_of: tuple = (None, None, None)

    def exit_initialization_mode(self) -> None:
        self.config_error = self.check_parameters()
        if self.config_error:
            self.log_error(f"initialization failed: {self.config_error}")
        self.initialized = True
        self.mark_outputs_stale()

    def compute_outputs(self) -> None:
        values = self.values
        code = values["scenario"]
        kind, known, scenario = self._scenario_of
        if type(code) is not kind or code != known:
            # A bad code is reported at initialization; r holds.
            scenario = SCENARIOS[SCENARIO.name_of(code)] if SCENARIO.check(code) is None else None
            self._scenario_of = (type(code), code, scenario)
        if scenario is not None:
            values["r"] = scenario.command(self.time - values["scenario_start"])

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self.config_error:
            return self.refuse_step(f"not initialized: {self.config_error}")
        if not 0.0 < step_size <= MAX_COMMUNICATION_STEP:  # NaN fails it as well
            problem = self.check_step_size(step_size, MAX_COMMUNICATION_STEP)
            return self.refuse_step(f"step at t = {current_time:g} s refused: {problem}")
        # The clock moves to current_time + step_size: mark_outputs_stale(), inline (per step).
        self._outputs_stale = True
        return True
