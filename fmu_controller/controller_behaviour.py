"""The S-DMRAC controller FMU's behaviour, for FMI 2.0 and FMI 3.0 alike (no pythonfmu import).

Maps FMI variables to :class:`fmu_controller.controller.AdaptiveController`
and back; all control math lives in the core.  ``delta_a``, ``u_ad``,
``u_ad_std`` and the tracking errors depend directly on the inputs at the
same communication point (declared in ``ModelStructure``): set ``phi``, ``p``
and ``r`` at ``t_k``, read ``delta_a`` and apply it to the plant over
``[t_k, t_k + h]`` (Gauss-Seidel), or read it with the previous inputs in a
Jacobi master (one step of delay).  ``doStep(t_k, h)`` then adapts the
weights with the inputs of ``t_k``.

Pseudo-control hedging (:mod:`fmu_controller.hedging`): with ``hedging =
measured`` the input ``delta_a_applied`` is the actuator's output at
``t_k`` (connect the plant's output of that name); ``phi_m``, ``p_m``,
``e_phi``, ``e_p`` and ``hedge`` depend on it directly, ``delta_a`` does not.
A ``measured`` controller whose ``delta_a_applied`` was never set (by a set
that was accepted) refuses to step (``Discard``, naming the variable), as it
does any bad input.

In initialization mode the outputs follow the inputs and parameters as
declared: they are computed by a provisional core built from the current
parameter values and start time (rebuilt when one changes), and that very core
is the one kept at ``exitInitializationMode``, so the outputs read just before
it equal those read just after it, and the run is the same as without the read.

The FMU scripts combine :class:`SDMRACControllerBehaviour` with an FMI
adapter: :mod:`fmu_controller.controller_fmu` (FMI 2.0) and
:mod:`fmu_controller.controller_fmu3` (FMI 3.0).

Every callback that computes runs with one BLAS thread and gives the host
its own thread counts back on return (:mod:`fmu_controller.blas_threads`).
"""
from __future__ import annotations

from dataclasses import replace
from typing import Any

from fmu_common.slave_core import DefaultExperiment, SlaveCore
from fmu_common.state_schema import any_record, boolean, finite, optional, record
from fmu_common.variables import Variable
from fmu_controller.blas_threads import limiting_available, one_blas_thread
from fmu_controller.config import MAX_WEIGHTS, PARAMETERS, ConfigError, ControllerConfig
from fmu_controller.controller import build_controller
from fmu_controller.modes import MODES

#: Largest communication step the FMU accepts [s].
MAX_COMMUNICATION_STEP = 10.0

_X = ("phi", "p")
_XR = ("phi", "p", "r")
_APPLIED = "delta_a_applied"

VARIABLES: tuple[Variable, ...] = (
    Variable("phi", "Real", "input", "Measured roll angle", start=0.0, unit="rad", min=-100.0, max=100.0),
    Variable("p", "Real", "input", "Measured roll rate", start=0.0, unit="rad/s", min=-1e3, max=1e3),
    Variable("r", "Real", "input", "Reference command for the roll angle", start=0.0, unit="rad",
             min=-100.0, max=100.0),
    Variable("delta_a", "Real", "output", "Control u = -Kx x + kr r - u_ad (roll acceleration "
             "command), to hold over the coming step", unit="rad/s2", depends_on=_XR),
    Variable("u_ad", "Real", "output", "Adaptive element W^T Phi(x), the estimate of Delta "
             "(one feature draw in sdmrac)", unit="rad/s2", depends_on=_X),
    Variable("u_ad_mean", "Real", "output", "Mean estimate W^T mean_i(Phi_i(x)) over the feature "
             "draws, the centre of the confidence band (= u_ad for deterministic modes)",
             unit="rad/s2", depends_on=_X),
    Variable("u_ad_std", "Real", "output", "Standard deviation of W^T Phi_i over the feature "
             "draws (0 for deterministic modes)", unit="rad/s2", min=0.0, depends_on=_X),
    Variable("phi_m", "Real", "output", "Reference model roll angle (hedged: moved back by what "
             "the actuator did not deliver)", unit="rad", depends_on=(_APPLIED,)),
    Variable("p_m", "Real", "output", "Reference model roll rate (hedged)", unit="rad/s",
             depends_on=(_APPLIED,)),
    Variable("e_phi", "Real", "output", "Tracking error phi - phi_m", unit="rad",
             depends_on=("phi", _APPLIED)),
    Variable("e_p", "Real", "output", "Tracking error p - p_m", unit="rad/s",
             depends_on=("p", _APPLIED)),
    Variable("W_norm", "Real", "output", "Euclidean norm of the output-layer weights W", min=0.0),
    Variable("n_weights", "Integer", "output", f"Number of meaningful W_i outputs (<= {MAX_WEIGHTS})",
             min=0, max=MAX_WEIGHTS),
    *(Variable(f"W_{i}", "Real", "output", f"Output-layer weight {i} (0 beyond n_weights)")
      for i in range(1, MAX_WEIGHTS + 1)),
    Variable("buffer_size", "Integer", "output", "Data points in the training buffer", min=0),
    Variable("train_count", "Integer", "output", "Completed (accepted) training rounds", min=0),
    Variable("train_rejected", "Integer", "output", "Training rounds rejected for non-finite "
             "loss or weights", min=0),
    Variable("train_loss", "Real", "output", "Loss of the last accepted training round "
             "(0 before the first)", min=0.0),
    *PARAMETERS,
    # Hedging (appended: the value references above stay).
    Variable(_APPLIED, "Real", "input", "The actuator's output at this communication point (e.g. "
             "the plant's delta_a_applied), for hedging = measured; ignored otherwise",
             start=0.0, unit="rad/s2", min=-1e6, max=1e6),
    Variable("delta_a_cmd", "Real", "output", "The control before the position limit: "
             "u_cmd = -Kx x + kr r - u_ad (delta_a is it clipped to delta_a_limit)",
             unit="rad/s2", depends_on=_XR),
    Variable("hedge", "Real", "output", "Mean over the step that ended here of the hedge "
             "nu_h = u_cmd - a, the part of the command the actuator did not deliver, by which "
             "the reference model was moved back (0 without hedging)", unit="rad/s2",
             depends_on=(_APPLIED,)),
)

_W_NAMES = tuple(f"W_{i}" for i in range(1, MAX_WEIGHTS + 1))
#: Value reference of delta_a_applied (value references are the positions in VARIABLES).
_APPLIED_VR = [v.name for v in VARIABLES].index(_APPLIED)
_STAT_NAMES = ("buffer_size", "train_count", "train_rejected", "train_loss")
#: The behaviour's part of an FMU state (the controller's own is AdaptiveController.state_schema).
_CORE_SCHEMA = optional(record({"controller": any_record, "applied_set": boolean}))


class SDMRACControllerBehaviour(SlaveCore):
    """Stochastic deep MRAC (with DMRAC, MRAC and the linear baseline as modes)."""

    author = "S-DMRAC project"
    description = ("Model reference adaptive controller for phi_dot = p, p_dot = u + Delta(x): "
                   f"modes {', '.join(MODES)}")
    VARIABLES = VARIABLES
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=100.0, step_size=0.01)

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.core = None
        #: Whether the host ever set delta_a_applied (hedging = measured needs it).
        self.applied_set = False
        #: ``(parameter values and start time, core built from them)``: the core whose outputs
        #: are read before initialization, and kept at exitInitializationMode if they still hold.
        self._provisional: tuple | None = None

    # Whether delta_a_applied was ever set (by a call that was applied), seen on both ways in:
    # the per-step bulk setter and the single-variable one (one attribute test once it is set).
    def _set(self, vrs, values, type_, function) -> bool:
        applied = super()._set(vrs, values, type_, function)
        if applied and not self.applied_set and type_ == "Real":
            self.applied_set = any(vr & 0xFFFFFFFF == _APPLIED_VR for vr in vrs)
        return applied

    def _write(self, name, value, function) -> bool:
        applied = super()._write(name, value, function)
        if applied and name == _APPLIED:
            self.applied_set = True
        return applied

    # Before initialization the outputs follow the inputs and parameters as declared: they are
    # those of a provisional core built from the current values, the very core the FMU keeps at
    # exitInitializationMode (so they equal the outputs read after it).
    def _configuration(self) -> tuple:
        return (self.start_time, *(self.values[v.name] for v in PARAMETERS))

    def _provisional_core(self):
        """The core of the current parameter values and start time (built once for them), or
        ``None`` if they are not a valid configuration (exitInitializationMode says why)."""
        key = self._configuration()
        if self._provisional is None or self._provisional[0] != key:
            self._drop_provisional()
            try:
                core = build_controller(ControllerConfig.from_values(
                    {v.name: self.values[v.name] for v in PARAMETERS}), self.start_time)
            except (ConfigError, OSError, RuntimeError):
                core = None
            self._provisional = (key, core)
        return self._provisional[1]

    def _drop_provisional(self) -> None:
        if self._provisional is not None and self._provisional[1] is not None:
            self._provisional[1].close(save=False)
        self._provisional = None

    def _build_core(self, config: ControllerConfig):
        """The core of ``config``: the provisional one if it was built for the same values."""
        if self._provisional is not None and self._provisional[0] == self._configuration() \
                and self._provisional[1] is not None:
            core, self._provisional = self._provisional[1], None
            return core
        self._drop_provisional()
        return build_controller(config, self.start_time)

    @one_blas_thread
    def exit_initialization_mode(self) -> None:
        self.initialized = True
        self.mark_outputs_stale()
        try:
            config = ControllerConfig.from_values(
                {v.name: self.values[v.name] for v in PARAMETERS})
            self.core = self._build_core(config)
        except (ConfigError, OSError, RuntimeError) as exc:
            self._drop_provisional()
            self.config_error = str(exc)
            self.log_error(f"initialization failed: {exc}")
            return
        if config.deep and not limiting_available():
            self.log_warning("threadpoolctl is not installed: the controller computes with the "
                             "host's BLAS threads, which can make it several times slower on a "
                             "busy machine; install threadpoolctl")
        if config.gain_mismatch() > 1e-9:
            self.log_warning(
                f"gains Kx = ({config.Kx_phi:g}, {config.Kx_p:g}), kr = {config.kr:g} do not match "
                f"the reference model (omega_n = {config.omega_n:g}, zeta = {config.zeta:g}) for "
                f"the double integrator; the mismatch is left to the adaptive element")

    @one_blas_thread
    def core_state(self) -> dict | None:
        if self.core is None:
            return None
        return {"controller": self.core.get_state(), "applied_set": self.applied_set}

    @one_blas_thread
    def restore_core_state(self, state: dict | None, values: dict) -> None:
        core = self._core_from_state(state, values)  # a new core: a refusal leaves this one as is
        if self.core is not None:
            self.core.close(save=False)
        self.core = core
        self.applied_set = state is not None and state["applied_set"]

    @staticmethod
    def _core_from_state(state: dict | None, values: dict, check_only: bool = False):
        """A core of the parameter ``values`` restored to ``state`` (``None``: none); raises
        naming the field that does not fit.  ``check_only``: a core of the same shapes, without
        the side effects of the configuration (worker process, weights files)."""
        problem = _CORE_SCHEMA(state, "core") or (
            None if state is None else finite(state["controller"].get("start_time"),
                                              "core.controller.start_time"))
        if problem is not None:
            raise ValueError(problem)
        if state is None:
            return None
        config = ControllerConfig.from_values({v.name: values[v.name] for v in PARAMETERS})
        if check_only:
            config = replace(config, trainer="sync", weights_file="", save_weights_file="")
        core = build_controller(config, state["controller"]["start_time"])
        try:
            core.set_state(state["controller"])
        except BaseException:
            core.close(save=False)
            raise
        return core

    @classmethod
    @one_blas_thread
    def core_problem(cls, core: Any, values: dict) -> str | None:
        try:
            built = cls._core_from_state(core, values, check_only=True)
        except Exception as exc:  # noqa: BLE001 (a state from outside: any failure refuses it)
            return str(exc) or type(exc).__name__
        if built is not None:
            built.close(save=False)
        return None

    def on_tunable_change(self, name: str) -> None:
        if self.core is not None:
            self.core.retune(**{name: self.values[name]})

    @one_blas_thread
    def compute_outputs(self) -> None:
        core = self.core
        if core is None:
            if self.initialized:  # initialization failed: the outputs keep their values
                return
            core = self._provisional_core()
            if core is None:
                return
        v = self.values
        ev = core.evaluate(v["phi"], v["p"], v["r"], v[_APPLIED])
        v["delta_a"] = ev.delta_a
        v["delta_a_cmd"] = ev.delta_a_cmd
        v["hedge"] = ev.hedge
        v["u_ad"] = ev.u_ad
        v["u_ad_mean"] = ev.u_ad_mean
        v["u_ad_std"] = ev.u_ad_std
        v["phi_m"], v["p_m"] = ev.x_m.tolist()
        v["e_phi"], v["e_p"] = ev.e.tolist()
        w = core.W.tolist()
        v["W_norm"] = core.W_norm
        v["n_weights"] = len(w)
        v.update(zip(_W_NAMES, w))
        stats = core.learner_stats()
        for name in _STAT_NAMES:
            v[name] = stats[name]

    @one_blas_thread
    def do_step(self, current_time: float, step_size: float) -> bool:
        if self.core is None:
            return self.refuse_step(f"not initialized: {self.config_error or 'no configuration'}")
        problem = (self.check_step_size(step_size, MAX_COMMUNICATION_STEP) or self.input_problem()
                   or self._hedging_problem())
        if problem:
            return self.refuse_step(f"step at t = {current_time:g} s refused: {problem}")
        v = self.values
        self.core.time = current_time  # the host's clock (fmu_common.host_protocol)
        problem = self.core.advance(v["phi"], v["p"], v["r"], step_size, v[_APPLIED])
        self._log_core_messages()
        if problem:
            return self.refuse_step(f"step at t = {current_time:g} s refused: {problem}")
        self.mark_outputs_stale()
        return True

    def _hedging_problem(self) -> str | None:
        if self.core.hedging.mode == "measured" and not self.applied_set:
            return (f"hedging = measured but the input {_APPLIED} was never set: connect it to "
                    f"the actuator's output (e.g. the plant's {_APPLIED}), or use hedging = model")
        return None

    def _log_core_messages(self) -> None:
        log = {"error": self.log_error, "warning": self.log_warning}
        for level, msg in self.core.drain_messages():
            log.get(level, self.log_event)(msg)

    @one_blas_thread
    def terminate(self) -> None:
        # Never raises (that would be fmi2Fatal and keep the host from freeing the instance): a
        # failed save comes back as an error message of the core, anything unexpected is logged.
        if self.core is None:
            return
        try:
            self.core.close()
        except Exception as exc:  # noqa: BLE001 (reported through FMI, not raised)
            self.log_error(f"terminate: {type(exc).__name__}: {exc}")
        self._log_core_messages()
