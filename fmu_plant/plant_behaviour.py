"""The wing-rock plant FMU's behaviour, for FMI 2.0 and FMI 3.0 alike (no pythonfmu import).

Only maps FMI variables to the FMI-free models and back: the dynamics in
:mod:`fmu_plant.wing_rock`, the actuator (delay, position and rate limit) in
:mod:`fmu_common.actuator`, the measurement noise in
:mod:`fmu_plant.sensor_noise`.  The input ``delta_a`` is held constant over
each communication step.  A step that would leave the model's validity bound
(``|phi| <= phi_limit``, ``|p| <= p_limit``) or produce a non-finite state is
refused with ``Discard`` and the state (dynamics, actuator, noise sequence) is
left as it was; so is a step inside which the state overflows (``math`` raises).

Outputs at communication point ``t_k``: ``phi``, ``p`` are the measurements
(true state plus noise, see :mod:`fmu_plant.sensor_noise`), ``phi_true``,
``p_true`` the true state, ``Delta`` the true uncertainty there, and
``delta_a_applied`` the actuator output ``a(t_k)``: the value at the end of
the step just taken (no direct feedthrough), which without a rate limit is
the value applied over ``[t_k-1, t_k)``.  Before initialization the outputs
follow the parameters (``phi0``, ``p0``, the weights, the noise): an FMU state
saved then holds no core and is restored from the parameters it holds.  With every realistic condition at
its default (off) the plant is the paper's: the same arithmetic, bit for bit.

The FMU scripts combine :class:`WingRockPlantBehaviour` with an FMI adapter:
:mod:`fmu_plant.plant_fmu` (FMI 2.0, pythonfmu) and
:mod:`fmu_plant.plant_fmu3` (FMI 3.0, pythonfmu3).
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from fmu_common.slave_core import DefaultExperiment, SlaveCore
from fmu_common.state_schema import finite, items, like, list_of, optional, real, record
from fmu_common.variables import Variable
from fmu_plant import wing_rock
from fmu_common.actuator import Actuator, ActuatorState
from fmu_plant.sensor_noise import SensorNoise

#: Largest communication step the FMU accepts [s].
MAX_COMMUNICATION_STEP = 10.0
#: The validity bound of the model, and the words of the refusal when a step would leave it
#: (a master tells a diverging closed loop from other refusals by them).
BOUND = f"|phi| <= {wing_rock.PHI_LIMIT:g} rad, |p| <= {wing_rock.P_LIMIT:g} rad/s"
LEAVES_BOUND = "leaves the model's validity bound"
_PHI_LIMIT, _P_LIMIT = wing_rock.PHI_LIMIT, wing_rock.P_LIMIT

_W_DESCRIPTIONS = (
    "bias", "roll-angle coefficient", "roll-rate coefficient",
    "|phi| p coefficient", "|p| p coefficient", "phi^3 coefficient")

#: The parameters Delta depends on: W0..W5 and the extra terms (the initial dependencies of Delta).
_WEIGHT_NAMES = (*(f"W{i}" for i in range(6)), "U_sin", "U_bump")

VARIABLES: tuple[Variable, ...] = (
    Variable("delta_a", "Real", "input", "Aileron command as roll acceleration, held over the step",
             start=0.0, unit="rad/s2", min=-1e6, max=1e6),
    Variable("phi", "Real", "output", "Measured roll angle: phi_true plus sensor noise", unit="rad",
             initial_depends_on=("phi0", "sensor_noise_phi", "seed")),
    Variable("p", "Real", "output", "Measured roll rate: p_true plus sensor noise", unit="rad/s",
             initial_depends_on=("p0", "sensor_noise_p", "seed")),
    Variable("Delta", "Real", "output", "True model uncertainty Delta(phi, p) at the current state",
             unit="rad/s2", initial_depends_on=(*_WEIGHT_NAMES, "phi0", "p0")),
    *(Variable(f"W{i}", "Real", "parameter",
               f"Uncertainty weight W{i} ({_W_DESCRIPTIONS[i]}) of Delta = W0 + W1 phi + W2 p "
               f"+ W3 |phi| p + W4 |p| p + W5 phi^3",
               start=wing_rock.PAPER_WEIGHTS[i], min=-1e3, max=1e3) for i in range(6)),
    Variable("phi0", "Real", "parameter", "Initial roll angle (paper: 1 deg)",
             start=wing_rock.PAPER_X0[0], unit="rad", min=-wing_rock.PHI_LIMIT, max=wing_rock.PHI_LIMIT),
    Variable("p0", "Real", "parameter", "Initial roll rate (paper: 1 deg/s)",
             start=wing_rock.PAPER_X0[1], unit="rad/s", min=-wing_rock.P_LIMIT, max=wing_rock.P_LIMIT),
    Variable("max_step", "Real", "parameter",
             "Largest internal RK4 step; each communication step is split into equal substeps",
             start=wing_rock.DEFAULT_MAX_STEP, unit="s", min=1e-6, max=0.1),
    # Realistic conditions, all off by default (appended: the value references above stay).
    Variable("phi_true", "Real", "output", "True roll angle (without sensor noise)", unit="rad",
             min=-wing_rock.PHI_LIMIT, max=wing_rock.PHI_LIMIT, initial_depends_on=("phi0",)),
    Variable("p_true", "Real", "output", "True roll rate (without sensor noise)", unit="rad/s",
             min=-wing_rock.P_LIMIT, max=wing_rock.P_LIMIT, initial_depends_on=("p0",)),
    Variable("delta_a_applied", "Real", "output",
             "Actuator output at the communication point (after delay, position and rate limit): "
             "the value at the end of the step just taken; 0 before the first step",
             unit="rad/s2", initial_depends_on=()),
    Variable("sensor_noise_phi", "Real", "parameter",
             "Standard deviation of the Gaussian noise on the measured phi, one draw per "
             "communication point (0: none)", start=0.0, unit="rad", min=0.0, max=1.0),
    Variable("sensor_noise_p", "Real", "parameter",
             "Standard deviation of the Gaussian noise on the measured p, one draw per "
             "communication point (0: none)", start=0.0, unit="rad/s", min=0.0, max=10.0),
    Variable("seed", "Integer", "parameter", "Seed of the sensor noise sequence",
             start=0, min=0, max=2**31 - 1),
    Variable("delta_a_limit", "Real", "parameter",
             "Actuator position limit: |delta_a_applied| <= delta_a_limit (0: no limit)",
             start=0.0, unit="rad/s2", min=0.0, max=1e6),
    Variable("delta_a_rate_limit", "Real", "parameter",
             "Actuator rate limit: |d delta_a_applied/dt| <= delta_a_rate_limit, a ramp inside "
             "the step (0: no limit)", start=0.0, unit="rad/s3", min=0.0, max=1e9),
    Variable("delta_a_delay", "Real", "parameter",
             "Transport delay of the command delta_a, exact for any delay (0: none)",
             start=0.0, unit="s", min=0.0, max=10.0),
    # A matched uncertainty outside the wing-rock basis, off by default (appended as well).
    Variable("U_sin", "Real", "parameter",
             "Coefficient of the extra term U_sin sin(2 phi) cos(p) added to Delta (0: none)",
             start=0.0, unit="rad/s2", min=-1e3, max=1e3),
    Variable("U_bump", "Real", "parameter",
             "Coefficient of the extra term U_bump exp(-((phi - 0.5)^2 + p^2) / (2 0.3^2)) added "
             "to Delta (0: none)", start=0.0, unit="rad/s2", min=-1e3, max=1e3),
)


#: A core state (:meth:`WingRockPlantBehaviour.core_state`), see :mod:`fmu_common.state_schema`.
_CORE_SCHEMA = record({
    "state": items(finite, finite), "W": list_of(finite, lengths=(6, 8)),
    "actuator": record({"position": real, "history": list_of(items(finite, real))}),
    "noise": record({"z": items(real, real),
                     "rng": optional(like(np.random.default_rng().bit_generator.state))})})


def parameter_problem(values: Mapping[str, Any]) -> str | None:
    """The first parameter value of the wrong kind or outside its declared range, as the FMU
    would log it, else ``None``.

    For hosts that check values before they build anything (the CLI); names
    that are not parameters are left to the caller.
    """
    spec = {v.name: v for v in VARIABLES if v.causality == "parameter"}
    for name, value in values.items():
        if name in spec:
            problem = spec[name].check(value)
            if problem is not None:
                return problem
    return None


def uncertainty_weights(values: Mapping[str, Any]) -> tuple[float, ...]:
    """The weights :func:`fmu_plant.wing_rock.uncertainty` takes: ``W0..W5``, followed by
    ``U_sin, U_bump`` only when one of them is non-zero (so that by default the arithmetic
    is the paper's, bit for bit)."""
    W = tuple(values[f"W{i}"] for i in range(6))
    extra = (values["U_sin"], values["U_bump"])
    return W + extra if any(extra) else W


class WingRockPlantBehaviour(SlaveCore):
    """Wing-rock roll dynamics with matched uncertainty (Joshi & Chowdhary, S-DMRAC)."""

    author = "S-DMRAC project"
    description = "Wing-rock roll dynamics: phi_dot = p, p_dot = delta_a + Delta(phi, p)"
    VARIABLES = VARIABLES
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=100.0, step_size=0.01)

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self._start_from(self.values)

    def _start_from(self, values: dict) -> None:
        """The state at the first communication point for parameter ``values`` (checked)."""
        self.W = uncertainty_weights(values)
        self.state = (values["phi0"], values["p0"])
        self.actuator = Actuator(values["delta_a_limit"], values["delta_a_rate_limit"],
                                 values["delta_a_delay"])
        self.actuator_state = ActuatorState()
        self.noise = SensorNoise(values["sensor_noise_phi"], values["sensor_noise_p"], values["seed"])

    def exit_initialization_mode(self) -> None:
        self.config_error = self.check_parameters()
        if self.config_error:
            self.log_error(f"initialization failed: {self.config_error}")
        else:
            self._start_from(self.values)
        self.initialized = True
        self.mark_outputs_stale()

    def core_state(self) -> dict | None:
        if not self.initialized or self.config_error:
            return None  # the state follows the parameters (before a successful initialization)
        actuator = self.actuator_state
        return {"state": list(self.state), "W": list(self.W),
                "actuator": {"position": actuator.position,
                             "history": [list(entry) for entry in actuator.history]},
                "noise": self.noise.state()}

    def restore_core_state(self, state: dict | None, values: dict) -> None:
        if state is None:  # saved before a successful initialization
            if parameter_problem(values) is None:
                self._start_from(values)
            return
        self.state, self.W, self.actuator, self.actuator_state, self.noise = \
            self._core_from_state(state, values)

    @staticmethod
    def _core_from_state(state: dict, values: dict) -> tuple:
        """``(state, W, actuator, actuator state, noise)`` of a core state for the parameter
        ``values``; ``ValueError`` naming the field that does not fit."""
        problem = _CORE_SCHEMA(state, "core")
        if problem is not None:
            raise ValueError(problem)
        noise = SensorNoise(values["sensor_noise_phi"], values["sensor_noise_p"], values["seed"])
        noise.restore(state["noise"])
        actuator = Actuator(values["delta_a_limit"], values["delta_a_rate_limit"], values["delta_a_delay"])
        history = tuple((float(t), float(u)) for t, u in state["actuator"]["history"])
        return (tuple(float(x) for x in state["state"]), tuple(float(w) for w in state["W"]), actuator,
                ActuatorState(float(state["actuator"]["position"]), history), noise)

    @classmethod
    def core_problem(cls, core: Any, values: dict) -> str | None:
        if core is None:
            return None
        try:
            cls._core_from_state(core, values)
        except Exception as exc:  # noqa: BLE001 (a state from outside: any failure refuses it)
            return str(exc) or type(exc).__name__
        return None

    def compute_outputs(self) -> None:
        if self.config_error:
            return  # outputs keep their last (finite) values; every step is refused
        if not self.initialized:  # before initialization the state follows the parameters
            if self.check_parameters() is not None:
                return
            self._start_from(self.values)
        phi, p = self.state
        values = self.values
        values["phi"], values["p"] = self.noise.measure(phi, p)
        values["phi_true"], values["p_true"] = phi, p
        values["Delta"] = wing_rock.uncertainty(self.W, phi, p)
        values["delta_a_applied"] = self.actuator_state.position

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self.config_error:
            return self.refuse_step(f"not initialized: {self.config_error}")
        # The per-step path: one comparison for the step size (NaN fails it as well), the
        # cached input check; the messages come from the checks themselves.
        if not 0.0 < step_size <= MAX_COMMUNICATION_STEP or self.input_problem() is not None:
            problem = self.check_step_size(step_size, MAX_COMMUNICATION_STEP) or self.input_problem()
            return self.refuse_step(f"step at t = {current_time:g} s refused: {problem}")
        values = self.values
        try:
            segments, actuator_state = self.actuator.step(self.actuator_state, current_time,
                                                          step_size, values["delta_a"])
        except ValueError as exc:
            return self.refuse_step(f"step at t = {current_time:g} s refused: {exc}")
        phi, p = self.state
        max_step = values["max_step"]
        try:
            for duration, u, slope in segments:
                phi, p = wing_rock.integrate(self.W, phi, p, u, duration, max_step, slope)
        except (ValueError, OverflowError, ZeroDivisionError) as exc:  # the state blew up in the step
            return self.refuse_step(
                f"step at t = {current_time:g} s refused: the state {LEAVES_BOUND} {BOUND} within "
                f"the step ({type(exc).__name__}: {exc}; delta_a = {values['delta_a']:.6g})")
        if not (abs(phi) <= _PHI_LIMIT and abs(p) <= _P_LIMIT):
            return self.refuse_step(
                f"step at t = {current_time:g} s refused: state phi = {phi:.6g} rad, p = {p:.6g} rad/s "
                f"{LEAVES_BOUND} {BOUND} (delta_a = {values['delta_a']:.6g})")
        self.state, self.actuator_state = (phi, p), actuator_state
        self.noise.advance()
        self._outputs_stale = True  # mark_outputs_stale(), inline: the per-step path
        return True
