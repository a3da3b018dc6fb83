"""What a host may call when, and on whose clock: FMI's state machine for both versions (no pythonfmu).

:class:`HostProtocol` comes first in each adapter's bases, so pythonfmu's
calls of ``setup_experiment``, ``enter_initialization_mode``,
``exit_initialization_mode``, ``do_step`` and ``terminate`` reach it before
the behaviour's hooks of the same name, which it calls only when the call is
allowed.  The FMI state machine, reduced to what a co-simulation FMU without
event mode has (FMI 2.0 section 4.2.4, FMI 3.0 section 4.2.1)::

    instantiated --enterInitializationMode--> initialization mode
                 --exitInitializationMode---> simulating --terminate--> terminated

``setupExperiment`` (FMI 2.0) is allowed while instantiated; ``doStep`` while
simulating; a call out of this order is refused: the FMU logs an error and
does nothing, and the native loader (``cosim/native/fmu_loader.c``) returns
Error for every call during which an error was logged.  ``reset`` starts a
new instance (pythonfmu creates the Python object again).  A restored FMU
state brings its mode with it (fmusim restores a state saved while
simulating into a freshly instantiated FMU and steps on).

The clock is the host's.  The FMU's current time :attr:`SlaveCore.time` is
the start time the host gave (``fmi2SetupExperiment``, or
``fmi3EnterInitializationMode``, whose start time pythonfmu3 0.3.4 drops and
the loader passes on as a set of :data:`START_TIME_VR`), then ``t_k + h``
after each accepted ``doStep(t_k, h)``.  A ``doStep`` whose communication
point is not the current time (a jump ahead, a step back, NaN) is refused
with Discard and a message that says where the FMU is: it cannot roll back,
and it does not skip time; a host that wants to go back restores a saved FMU
state (``canGetAndSetFMUstate``).  A step too small to move the clock (``t + h == t``
in floating point) is refused with Discard as well: the FMU's time would stay while
its state moved (an actuator delay's history would then refuse every later step).  The
comparison allows for the rounding of
a host clock computed as ``t_0 + k h`` or summed step by step:
``|t - time| <= 1e-6 h + 8 ulp(|t|)``.

Anything that raises in these calls is reported as an error, never as an
exception: pythonfmu turns an exception into Fatal and then uses the Python
object it released, which crashes the host.  A Python warning issued during
them (numpy's ``RuntimeWarning: overflow ...``) goes to the FMI logger as a
``logStatusWarning`` message of the instance, not to the host's stderr; other
warnings of the process are shown as before (:func:`_show_warning`).
"""
from __future__ import annotations

import math
import os
import warnings
from typing import Any

#: The value reference through which the native loader hands the FMI 3.0 start time to the
#: FMU, in initialization mode (it is in no modelDescription; ``-DSTART_TIME_VR`` of the loader).
START_TIME_VR = 0xFFFFFFF0

INSTANTIATED = "instantiated"
INITIALIZATION = "in initialization mode"
SIMULATING = "simulating"
TERMINATED = "terminated"
PHASES = (INSTANTIATED, INITIALIZATION, SIMULATING, TERMINATED)


class _Running:
    """The instance whose mode-changing call is running on this interpreter, if any."""

    __slots__ = ("instance",)

    def __init__(self) -> None:
        self.instance: Any = None


_running = _Running()  # an instance: setting a class attribute costs 5x more (per step)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """``warnings.showwarning`` while an FMU's call runs: to that instance's FMI logger."""
    instance = _running.instance
    if instance is None:
        _host_show_warning(message, category, filename, lineno, file, line)
        return
    instance.log_warning(f"{category.__name__}: {message} ({os.path.basename(filename)}:{lineno})")


_host_show_warning = warnings.showwarning
warnings.showwarning = _show_warning


def clock_tolerance(t: float, h: float) -> float:
    """How far [s] a communication point ``t`` may lie from the FMU's time for a step ``h``:
    ``1e-6 h + 8 ulp(|t|)`` (rounding of a host's clock; one step is far outside it)."""
    return 1e-6 * abs(h) + 8.0 * math.ulp(abs(t))


class HostProtocol:
    """The FMI calls that change the FMU's mode, checked against the state machine and the clock.

    Mixed into an adapter before :class:`~fmu_common.slave_core.SlaveCore`,
    whose ``phase``, ``time``, ``start_time``, ``FMI`` and log helpers it uses.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._behaviour_step = super().do_step  # the behaviour's, looked up once (per-step path)

    def setup_experiment(self, start_time: float, stop_time: float | None = None,
                         tolerance: float | None = None) -> None:
        if self.phase != INSTANTIATED:
            self.log_error(f"{self.FMI}SetupExperiment refused: the FMU is {self.phase}; the start "
                           f"time is given once, before {self.FMI}EnterInitializationMode")
            return
        self.start_at(start_time, f"{self.FMI}SetupExperiment")

    def enter_initialization_mode(self) -> None:
        if self.phase != INSTANTIATED:
            self.log_error(f"{self.FMI}EnterInitializationMode refused: the FMU is {self.phase} "
                           f"(initialization mode is entered once, after instantiation)")
            return
        self.phase = INITIALIZATION
        self._guarded("EnterInitializationMode", super().enter_initialization_mode)

    def exit_initialization_mode(self) -> None:
        if self.phase != INITIALIZATION:
            self.log_error(f"{self.FMI}ExitInitializationMode refused: the FMU is {self.phase}, "
                           f"not in initialization mode")
            return
        self.phase = SIMULATING
        self._guarded("ExitInitializationMode", super().exit_initialization_mode)

    def do_step(self, current_time: float, step_size: float) -> bool:
        # The per-step path: two comparisons when the host's clock is the FMU's to the bit.
        if self.phase != SIMULATING:
            self.log_error(f"{self.FMI}DoStep refused: the FMU is {self.phase} (steps are taken "
                           f"after {self.FMI}ExitInitializationMode and before {self.FMI}Terminate)")
            return False
        if current_time != self.time and not (
                abs(current_time - self.time) <= clock_tolerance(self.time, step_size)):
            return self.refuse_step(  # also NaN: it fails both comparisons
                f"{self.FMI}DoStep at t = {current_time!r} s refused: the FMU is at "
                f"t = {self.time!r} s, where the previous step ended (or the start time); it "
                f"cannot skip time or roll back (restore a saved FMU state to go back)")
        if current_time + step_size == current_time and step_size > 0.0:  # h <= 0: the behaviour's
            return self.refuse_step(
                f"{self.FMI}DoStep at t = {current_time!r} s refused: the communication step size "
                f"{step_size!r} s is too small to move the clock (t + h == t in floating point)")
        _running.instance = self
        try:
            accepted = self._behaviour_step(current_time, step_size)
        except Exception as exc:  # noqa: BLE001 (an exception would be Fatal and crash the host)
            self.log_error(f"{self.FMI}DoStep failed: {type(exc).__name__}: {exc}")
            accepted = False
        _running.instance = None
        if accepted:
            self.time = current_time + step_size
        return accepted

    def terminate(self) -> None:
        if self.phase != SIMULATING:
            self.log_error(f"{self.FMI}Terminate refused: the FMU is {self.phase} (terminate "
                           f"ends a simulation, once, after {self.FMI}ExitInitializationMode)")
            return
        self.phase = TERMINATED
        self._guarded("Terminate", super().terminate)

    def _guarded(self, function: str, call, *args: Any) -> Any:
        """``call(*args)``, with an exception reported as an error of ``fmi2/3<function>``."""
        _running.instance = self
        try:
            return call(*args)
        except Exception as exc:  # noqa: BLE001 (an exception would be Fatal and crash the host)
            self.log_error(f"{self.FMI}{function} failed: {type(exc).__name__}: {exc}")
            return None
        finally:
            _running.instance = None
