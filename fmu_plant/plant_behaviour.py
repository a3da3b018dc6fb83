"""The wing-rock plant FMU's behaviour, for FMI 2.0 and FMI 3.0 alike (no pythonfmu import).

Only maps FMI variables to :mod:`fmu_plant.wing_rock` and back; the dynamics
live there.  The input ``delta_a`` is held constant over each communication
step.  A step that would leave the model's validity bound
(``|phi| <= phi_limit``, ``|p| <= p_limit``) or produce a non-finite state is
refused with ``Discard`` and the state is left as it was.

The FMU scripts combine :class:`WingRockPlantBehaviour` with an FMI adapter:
:mod:`fmu_plant.plant_fmu` (FMI 2.0, pythonfmu) and
:mod:`fmu_plant.plant_fmu3` (FMI 3.0, pythonfmu3).
"""
from __future__ import annotations

from fmu_common.slave_core import DefaultExperiment, SlaveCore
from fmu_common.variables import Variable
from fmu_plant import wing_rock

#: Largest communication step the FMU accepts [s].
MAX_COMMUNICATION_STEP = 10.0

_W_DESCRIPTIONS = (
    "bias", "roll-angle coefficient", "roll-rate coefficient",
    "|phi| p coefficient", "|p| p coefficient", "phi^3 coefficient")

VARIABLES: tuple[Variable, ...] = (
    Variable("delta_a", "Real", "input", "Aileron command as roll acceleration, held over the step",
             start=0.0, unit="rad/s2", min=-1e6, max=1e6),
    Variable("phi", "Real", "output", "Roll angle", unit="rad", min=-wing_rock.PHI_LIMIT,
             max=wing_rock.PHI_LIMIT),
    Variable("p", "Real", "output", "Roll rate", unit="rad/s", min=-wing_rock.P_LIMIT,
             max=wing_rock.P_LIMIT),
    Variable("Delta", "Real", "output", "True model uncertainty Delta(phi, p) at the current state",
             unit="rad/s2"),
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
)


class WingRockPlantBehaviour(SlaveCore):
    """Wing-rock roll dynamics with matched uncertainty (Joshi & Chowdhary, S-DMRAC)."""

    author = "S-DMRAC project"
    description = "Wing-rock roll dynamics: phi_dot = p, p_dot = delta_a + Delta(phi, p)"
    VARIABLES = VARIABLES
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=100.0, step_size=0.01)

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.state = (self.values["phi0"], self.values["p0"])
        self.W = wing_rock.PAPER_WEIGHTS

    def exit_initialization_mode(self) -> None:
        self.config_error = self.check_parameters()
        if self.config_error:
            self.log_error(f"initialization failed: {self.config_error}")
        self.W = tuple(self.values[f"W{i}"] for i in range(6))
        self.state = (self.values["phi0"], self.values["p0"])
        self.initialized = True
        self.mark_outputs_stale()

    def core_state(self) -> dict:
        return {"state": list(self.state), "W": list(self.W)}

    def restore_core_state(self, state: dict, values: dict) -> None:
        phi, p = (float(x) for x in state["state"])
        W = tuple(float(w) for w in state["W"])
        if len(W) != 6:
            raise ValueError("plant state must hold 6 weights")
        self.state, self.W = (phi, p), W

    def compute_outputs(self) -> None:
        if self.config_error:
            return  # outputs keep their last (finite) values; every step is refused
        if not self.initialized:  # before initialization the state follows the parameters
            if self.check_parameters() is not None:
                return
            self.state = (self.values["phi0"], self.values["p0"])
            self.W = tuple(self.values[f"W{i}"] for i in range(6))
        phi, p = self.state
        self.values["phi"] = phi
        self.values["p"] = p
        self.values["Delta"] = wing_rock.uncertainty(self.W, phi, p)

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self.config_error:
            return self.refuse_step(f"not initialized: {self.config_error}")
        problem = self.check_step_size(step_size, MAX_COMMUNICATION_STEP) or self.input_problem()
        if problem:
            return self.refuse_step(f"step at t = {current_time:g} s refused: {problem}")
        phi, p = wing_rock.integrate(self.W, *self.state, self.values["delta_a"], step_size,
                                     self.values["max_step"])
        if not (abs(phi) <= wing_rock.PHI_LIMIT and abs(p) <= wing_rock.P_LIMIT):
            return self.refuse_step(
                f"step at t = {current_time:g} s refused: state phi = {phi:.6g} rad, p = {p:.6g} rad/s "
                f"leaves the model's validity bound |phi| <= {wing_rock.PHI_LIMIT:g} rad, "
                f"|p| <= {wing_rock.P_LIMIT:g} rad/s (delta_a = {self.values['delta_a']:.6g})")
        self.state = (phi, p)
        self.mark_outputs_stale()
        return True
