"""Fixed-step co-simulation master on fmpy's low-level FMI 2.0 and FMI 3.0 APIs.

A system is a set of named FMU instances, time-signal sources and
connections ``"src_instance.output" -> "dst_instance.input"``.  At every
communication point ``t_k = t_0 + k h`` the master exchanges values, records
every output, then calls ``doStep(t_k, h)`` on every instance.

Exchange orders:

* ``gauss-seidel`` (default): instances are visited in ``order``; each one's
  inputs are set from the *current* outputs of its sources, and an instance's
  outputs are read again after its inputs changed if it has direct
  feedthrough.  With ``order = [controller, plant]`` the plant receives the
  command computed from the same instant's measurement, ``u_k = g(x_k)``.
* ``jacobi``: all outputs are read first, then all inputs are set, as in
  libcosim's fixed-step algorithm and fmpy.ssp.  Every feedthrough path then
  carries one communication step of delay, ``u_k = g(x_{k-1})``.

Before the first step, values are exchanged once in initialization mode (as
libcosim, Ecos and FMU containers do), so every input starts from its
source's initial value: with Jacobi, ``u_0 = g(x_0)``.

The recorded row at ``t_k`` holds the values that were exchanged at ``t_k``.
Instances are always terminated and freed, also when a call fails; a failure
raises :class:`SimulationError` carrying the results recorded so far.

FMI 2.0 and FMI 3.0 co-simulation FMUs can be mixed in one system: each
instance talks its own version (``fmi2SetupExperiment`` or the start time of
``fmi3EnterInitializationMode``, ``fmi2GetReal`` or ``fmi3GetFloat64``, ...),
and values are exchanged through one float64 array, so a Real output can
feed a Float64 input.  An FMI 3.0 instance runs without event mode and
early return; a step that asks to terminate the simulation ends the run.
The per-step calls of both versions go straight to the C functions over
preallocated ctypes arrays (:mod:`cosim.fmi_direct`).
"""
from __future__ import annotations

import math
import shutil
import signal
import threading
import tempfile
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE,
                       fmi2True, fmi2Warning)
from fmpy.fmi3 import FMU3Slave

from fmu_common.errors import SdmracError

from . import fmi_direct
from .archive import read_model_description, safe_extract
from .names import fmu_values

ALGORITHMS = ("gauss-seidel", "jacobi")
_STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")


class MasterError(SdmracError):
    """A problem with the system description: unknown names, missing connections."""


class SimulationError(Exception):
    """An FMU call failed during a run; ``result`` holds the rows recorded before it."""

    def __init__(self, message: str, result: "Result", interrupted: bool = False) -> None:
        super().__init__(message)
        self.result = result
        self.interrupted = interrupted


@dataclass
class LogRecord:
    instance: str
    status: str
    category: str
    message: str


@dataclass
class Result:
    """Recorded trajectories: a structured array with ``time`` and ``instance.variable`` columns."""

    data: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)
    log: list[LogRecord] = field(default_factory=list)
    #: Wall time [s] of each ``exchange`` and ``doStep.<instance>`` call of a completed run, and
    #: ``exchange.<instance>``: the part of each exchange spent in that instance's get/set calls.
    timings: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def columns(self) -> tuple[str, ...]:
        return self.data.dtype.names

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name]


@dataclass
class _Port:
    instance: str
    name: str
    vr: int
    type: str


class _Instance:
    """One FMU instance: its fmpy handle, variables and the calls that differ between FMI versions."""

    def __init__(self, name: str, path: Path, md: Any, unzip_dir: Path, logger,
                 on_log: Callable[..., None]) -> None:
        self.name = name
        self.path = path
        self.md = md
        self.fmi3 = md.fmiVersion == "3.0"
        self.variables = {v.name: v for v in md.modelVariables}
        self.inputs = [v for v in md.modelVariables if v.causality == "input"]
        self.outputs = [v for v in md.modelVariables if v.causality == "output"]
        self.feedthrough = any(u.dependencies is None or len(u.dependencies) > 0 for u in md.outputs)
        fmu_class = FMU3Slave if self.fmi3 else FMU2Slave
        self.fmu = fmu_class(guid=md.guid, unzipDirectory=str(unzip_dir),
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        if self.fmi3:
            # FMI 3.0 callbacks carry no instance name: one closure per instance supplies it.
            name_bytes = name.encode()
            self.log_message = lambda env, status, category, message: on_log(
                env, name_bytes, status, category, message)
        else:
            self.callbacks = fmi2CallbackFunctions()
            self.callbacks.logger = logger
            # FMI requires memory callbacks even if the FMU does not use them.
            self.callbacks.allocateMemory = defaultCallbacks.allocateMemory
            self.callbacks.freeMemory = defaultCallbacks.freeMemory
        self.prefix = "fmi3" if self.fmi3 else "fmi2"
        self.instantiated = False
        self.initialized = False

    def variable(self, name: str):
        try:
            return self.variables[name]
        except KeyError:
            raise MasterError(f"instance '{self.name}' has no variable '{name}' ({self.path.name})") from None

    def instantiate(self, logging_on: bool) -> None:
        if self.fmi3:
            self.fmu.instantiate(loggingOn=logging_on, logMessage=self.log_message)
        else:
            self.fmu.instantiate(loggingOn=logging_on, callbacks=self.callbacks)
        self.instantiated = True

    def setup_experiment(self, start_time: float, stop_time: float) -> None:
        """FMI 2.0 only; FMI 3.0 takes the times in :meth:`enter_initialization_mode`."""
        if not self.fmi3:
            self.fmu.setupExperiment(startTime=start_time, stopTime=stop_time)

    def enter_initialization_mode(self, start_time: float, stop_time: float) -> None:
        if self.fmi3:
            self.fmu.enterInitializationMode(startTime=start_time, stopTime=stop_time)
        else:
            self.fmu.enterInitializationMode()

    def set(self, type_: str, vrs: list[int], values: list[Any]) -> None:
        """Set values of one type through fmpy (parameters and start values, not per step)."""
        setter, cast = (_SETTERS3 if self.fmi3 else _SETTERS2)[type_]
        getattr(self.fmu, setter)(vrs, [cast(v) for v in values])

    def exchangeable(self, type_: str) -> bool:
        """Whether values of ``type_`` go through the master's float64 exchange."""
        return fmi_direct.exchangeable(self.fmi3, type_)

    def batch(self, get: bool, type_: str, vrs: list[int], cols: list[int]) -> fmi_direct.Batch:
        return fmi_direct.batch(self.fmu, get, type_, vrs, cols)


#: fmpy setter and value cast by modelDescription type, per FMI version.
_SETTERS2 = {"Real": ("setReal", float), "Integer": ("setInteger", int),
             "Enumeration": ("setInteger", int), "Boolean": ("setBoolean", bool),
             "String": ("setString", str)}
_SETTERS3 = {**{t: (f"set{t}", float) for t in ("Float32", "Float64")},
             **{t: (f"set{t}", int) for t in ("Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32",
                                              "Int64", "UInt64")},
             "Enumeration": ("setInt64", int), "Boolean": ("setBoolean", bool),
             "String": ("setString", str)}


class CoSimulation:
    """A system of FMUs stepped together at a fixed communication interval.

    ``fmus``: ``{instance_name: fmu_path}``; ``connections``: pairs
    ``("a.out", "b.in")``; ``sources``: ``{"name.var": f(t)}`` time signals that
    can feed inputs like an output; ``parameters``: ``{instance: {variable:
    value}}`` set before initialisation (parameters or start values of
    inputs that are not connected).  Every input must be connected or given a
    value in ``parameters``.
    """

    def __init__(self, fmus: Mapping[str, str | Path], connections: Iterable[tuple[str, str]] = (),
                 parameters: Mapping[str, Mapping[str, Any]] | None = None,
                 sources: Mapping[str, Callable[[float], float]] | None = None,
                 order: Sequence[str] | None = None, algorithm: str = "gauss-seidel",
                 logging_on: bool = True, echo_log: Callable[[LogRecord], None] | None = None) -> None:
        if algorithm not in ALGORITHMS:
            raise MasterError(f"unknown algorithm '{algorithm}'; expected one of {', '.join(ALGORITHMS)}")
        self.algorithm = algorithm
        self.paths = {name: Path(p) for name, p in fmus.items()}
        for name, path in self.paths.items():
            if not path.is_file():
                raise MasterError(f"FMU file of instance '{name}' not found: {path}")
        self.sources = dict(sources or {})
        self.parameters = {k: dict(v) for k, v in (parameters or {}).items()}
        self.connections = [tuple(c) for c in connections]
        self.order = list(order) if order is not None else list(self.paths)
        if sorted(self.order) != sorted(self.paths):
            raise MasterError(f"order {self.order} must list every instance exactly once: {list(self.paths)}")
        self.logging_on = logging_on
        self.echo_log = echo_log
        self.log: list[LogRecord] = []
        self._logger = fmi2CallbackLoggerTYPE(self._on_log)
        #: Each FMU's modelDescription, read once (every run reuses it).
        self.model_descriptions = {name: _model_description(path)
                                   for name, path in self.paths.items()}
        #: ``parameters`` as each FMU takes them (choices as codes where it declares numbers).
        self.fmu_parameters = self._typed_parameters()
        self._check_names()

    def _typed_parameters(self) -> dict[str, dict[str, Any]]:
        out = {}
        for inst, values in self.parameters.items():
            md = self.model_descriptions.get(inst)
            declared = {v.name: v.type for v in md.modelVariables} if md is not None else {}
            try:
                out[inst] = fmu_values(values, declared)
            except ValueError as exc:
                raise MasterError(f"instance '{inst}': {exc}") from None
        return out

    # ------------------------------------------------------------------ checks
    def _check_names(self) -> None:
        variables = {name: {v.name: v for v in md.modelVariables}
                     for name, md in self.model_descriptions.items()}
        for src in self.sources:
            inst = src.split(".", 1)[0]
            if "." not in src or inst in self.paths:
                raise MasterError(f"source '{src}' must be named 'name.variable' with a name that "
                                  f"is not an FMU instance")

        def lookup(ref: str, causality: str):
            inst, _, var = ref.partition(".")
            if inst not in variables:
                raise MasterError(f"unknown instance '{inst}' in '{ref}'; instances: {', '.join(variables)}")
            v = variables[inst].get(var)
            if v is None:
                names = [x.name for x in variables[inst].values() if x.causality == causality]
                raise MasterError(f"instance '{inst}' has no variable '{var}'; its {causality}s: "
                                  f"{', '.join(names)}")
            if v.causality != causality:
                raise MasterError(f"'{ref}' has causality {v.causality}, expected {causality}")
            return v

        seen: dict[str, str] = {}
        for src, dst in self.connections:
            if src not in self.sources:
                lookup(src, "output")
            lookup(dst, "input")
            if dst in seen:
                raise MasterError(f"input '{dst}' is connected twice ('{seen[dst]}' and '{src}')")
            seen[dst] = src
        for inst, values in self.fmu_parameters.items():
            if inst not in variables:
                raise MasterError(f"parameters given for unknown instance '{inst}'")
            for var in values:
                v = variables[inst].get(var)
                if v is None:
                    raise MasterError(f"instance '{inst}' has no variable '{var}'")
                if v.causality not in ("parameter", "input") and v.initial not in ("exact", "approx"):
                    raise MasterError(f"'{inst}.{var}' is a {v.causality} and cannot be set")
                if f"{inst}.{var}" in seen:
                    raise MasterError(f"'{inst}.{var}' is connected and also given a value")
        for inst, vs in variables.items():
            for v in vs.values():
                ref = f"{inst}.{v.name}"
                if v.causality == "input" and ref not in seen and v.name not in self.fmu_parameters.get(inst, {}):
                    raise MasterError(f"input '{ref}' is not connected and has no value")

    # ------------------------------------------------------------------ logging
    def _on_log(self, env, instance_name, status, category, message) -> None:
        rec = LogRecord(instance_name.decode("utf-8", "replace") if instance_name else "?",
                        _STATUS[status] if 0 <= status < len(_STATUS) else str(status),
                        category.decode("utf-8", "replace") if category else "",
                        message.decode("utf-8", "replace") if message else "")
        self.log.append(rec)
        if self.echo_log is not None:
            self.echo_log(rec)

    def _last_message(self, instance: str) -> str:
        for rec in reversed(self.log):
            if rec.instance == instance and rec.status in ("discard", "error", "fatal", "warning"):
                return " ".join(rec.message.split())  # one line, also for multi-line FMU messages
        return "no message from the FMU"

    # ------------------------------------------------------------------ run
    def run(self, stop_time: float, step_size: float, start_time: float = 0.0,
            progress: Callable[[int, int], None] | None = None, record_every: int = 1,
            timings: bool = True) -> Result:
        """Simulate from ``start_time`` to ``stop_time`` with communication step ``step_size``.

        The number of steps is ``round((stop - start) / h)``; ``stop - start``
        must be a whole multiple of ``h`` (to 1e-9 relative).  Every
        ``record_every``-th communication point is recorded (and always the
        last), so long runs need not keep every row in memory.  With
        ``timings`` the wall time of every call is kept (``Result.timings``,
        8 bytes per call).  A run whose records and timings would take more
        than half the memory available now is refused up front with a
        :class:`MasterError` that gives the estimate and the ``record_every``
        that fits (:func:`memory_problem`).

        Stages: :meth:`_load` (unzip, instantiate, parameters),
        :meth:`_initialize` (initialization mode and the first exchange),
        :meth:`_step` (exchange, record, ``doStep``); a failed FMU call or an
        interrupt becomes a :class:`SimulationError` with the rows recorded
        so far (:meth:`_failure`).
        """
        n_steps = _step_count(start_time, stop_time, step_size, record_every)
        problem = memory_problem(n_steps, record_every, self._recorded_columns(),
                                 2 * len(self.order) + 1 if timings else 0, available_memory())
        if problem:
            raise MasterError(problem)
        self.log.clear()
        workdir = Path(tempfile.mkdtemp(prefix="sdmrac-cosim-"))
        instances: dict[str, _Instance] = {}
        recorder = _Recorder(["time"], n_steps, record_every)
        interrupted = _InterruptFlag()
        try:
            self._load(workdir, instances, start_time, stop_time)
            plan = self._initialize(instances, start_time, stop_time)
            recorder = _Recorder(["time", *plan.record_names], n_steps, record_every)
            call_times, elapsed = self._step(instances, plan, recorder, start_time, step_size,
                                             n_steps, progress, interrupted, timings)
        except (_CallFailed, _Interrupted) as failure:
            raise self._failure(failure, recorder, start_time, step_size, stop_time) from None
        finally:
            interrupted.restore()
            for inst in instances.values():
                self._release(inst)
            shutil.rmtree(workdir, ignore_errors=True)
        result = self._result(recorder.columns, recorder.rows(), start_time, step_size, stop_time)
        result.metadata["wall_time_s"] = elapsed
        result.timings = call_times
        return result

    def _recorded_columns(self) -> int:
        """Values per recorded row: time, the sources and every exchangeable output."""
        outputs = sum(1 for md in self.model_descriptions.values() for v in md.modelVariables
                      if v.causality == "output" and fmi_direct.exchangeable(md.fmiVersion == "3.0", v.type))
        return 1 + len(self.sources) + outputs

    def _load(self, workdir: Path, instances: dict[str, _Instance], start_time: float,
              stop_time: float) -> None:
        """Unzip every FMU, instantiate it and set its parameters (into ``instances``, so that
        what was loaded is released also when a later one fails)."""
        name = ""
        try:
            for name, path in self.paths.items():
                unzip = workdir / name
                safe_extract(path, unzip)
                instances[name] = _Instance(name, path, self.model_descriptions[name], unzip,
                                            self._logger, self._on_log)
            for name in self.order:
                inst = instances[name]
                inst.instantiate(self.logging_on)
                inst.setup_experiment(start_time, stop_time)
                self._apply_parameters(inst)
        except FMICallException as exc:
            raise _CallFailed(name, start_time, "instantiate", exc) from None

    def _initialize(self, instances: dict[str, _Instance], start_time: float,
                    stop_time: float) -> _ExchangePlan:
        """Initialization mode with one exchange, as libcosim, Ecos and FMU containers do: every
        input then holds its source's initial value, also with Jacobi at ``t_0``."""
        name = ""
        try:
            for name in self.order:
                instances[name].enter_initialization_mode(start_time, stop_time)
            plan = _ExchangePlan(self, instances)
            name = "exchange"
            plan.exchange(start_time)
            for name in self.order:
                instances[name].fmu.exitInitializationMode()
                instances[name].initialized = True
                self._check_init_errors(instances[name])
        except FMICallException as exc:
            raise _CallFailed(name, start_time, "initialize", exc) from None
        return plan

    def _step(self, instances: dict[str, _Instance], plan: _ExchangePlan, recorder: "_Recorder",
              start_time: float, step_size: float, n_steps: int,
              progress: Callable[[int, int], None] | None,
              interrupted: "_InterruptFlag", keep_timings: bool) -> tuple[dict[str, np.ndarray], float]:
        """Exchange and record at every communication point, then ``doStep`` every instance;
        returns the wall time of every call (``{}`` unless ``keep_timings``) and of the whole
        loop [s]."""
        steppers = [(name, *fmi_direct.stepper(instances[name].fmu)) for name in self.order]
        # Wall time of every exchange and doStep call (a few clock reads per step).  Without
        # ``keep_timings`` each timer is one scratch slot that every step writes over (a
        # zero-stride view), so the loop is the same and the memory does not grow with the run.
        sizes = {"exchange": n_steps + 1, **{f"doStep.{name}": n_steps for name in self.order}}
        timings = {key: np.zeros(n) if keep_timings else
                   np.lib.stride_tricks.as_strided(np.zeros(1), (n,), (0,), writeable=True)
                   for key, n in sizes.items()}
        if keep_timings:  # and each instance's share of the exchange
            timings.update(plan.time_calls(n_steps + 1))
        exchange_timer = timings["exchange"]
        step_timers = [timings[f"doStep.{name}"] for name in self.order]
        clock = _time.perf_counter
        t = start_time
        name = "exchange"
        started = clock()
        try:
            for k in range(n_steps + 1):
                if interrupted.is_set:
                    raise KeyboardInterrupt
                t = start_time + k * step_size
                name = "exchange"
                t0 = clock()
                values = plan.exchange(t, k if keep_timings else None)
                recorder.record(k, t, values)
                t1 = clock()
                exchange_timer[k] = t1 - t0
                if k == n_steps:
                    break
                for (name, do_step, component), timer in zip(steppers, step_timers):
                    status = do_step(component, t, step_size, fmi2True)
                    t2 = clock()
                    timer[k] = t2 - t1
                    t1 = t2
                    if status > fmi2Warning:  # fmi3Warning is the same number
                        raise FMICallException(f"{instances[name].prefix}DoStep", status)
                if progress is not None:
                    progress(k + 1, n_steps)
        except FMICallException as exc:
            raise _CallFailed(name, t, "step", exc) from None
        except KeyboardInterrupt:
            raise _Interrupted(t) from None
        return timings if keep_timings else {}, clock() - started

    def _failure(self, failure: "_CallFailed | _Interrupted", recorder: "_Recorder", start: float,
                 step: float, stop: float) -> SimulationError:
        """The :class:`SimulationError` of a failed call or an interrupt, with the rows so far."""
        result = self._result(recorder.columns, recorder.rows(), start, step, stop)
        if isinstance(failure, _Interrupted):
            result.metadata["failure"] = f"interrupted at t = {failure.t:g} s"
            return SimulationError(f"interrupted by the user at t = {failure.t:g} s", result,
                                   interrupted=True)
        message = (f"{failure.instance} failed at t = {failure.t:g} s during {failure.phase}: "
                   f"{self._last_message(failure.instance)} ({failure.cause})")
        result.metadata["failure"] = message
        return SimulationError(message, result)

    def _check_init_errors(self, inst: _Instance) -> None:
        errors = [r.message for r in self.log if r.instance == inst.name and r.status in ("error", "fatal")]
        if errors:
            raise FMICallException(f"{inst.prefix}ExitInitializationMode (error logged)", 3)

    def _apply_parameters(self, inst: _Instance) -> None:
        groups: dict[str, tuple[list[int], list[Any]]] = {}
        for var, value in self.fmu_parameters.get(inst.name, {}).items():
            v = inst.variable(var)
            vrs, vals = groups.setdefault(v.type, ([], []))
            vrs.append(v.valueReference)
            vals.append(value)
        for type_, (vrs, vals) in groups.items():
            inst.set(type_, vrs, vals)

    def _release(self, inst: _Instance) -> None:
        if not inst.instantiated:
            inst.fmu.freeLibrary()
            return
        try:
            if inst.initialized:
                inst.fmu.terminate()
        except Exception:  # noqa: BLE001 - best effort: the instance is freed below anyway
            pass
        try:
            inst.fmu.freeInstance()
        except Exception:  # noqa: BLE001
            pass

    def _result(self, columns: list[str], rows: np.ndarray, start: float, step: float,
                stop: float) -> Result:
        # The recorded rows seen as a structured array with one float64 field per column: a
        # view of the recorder's buffer, not a copy (long runs keep one copy in memory).
        dtype = np.dtype([(c, "f8") for c in columns])
        data = np.ascontiguousarray(rows).view(dtype).reshape(len(rows))
        meta = {"algorithm": self.algorithm, "order": self.order, "start_time": start,
                "stop_time": stop, "step_size": step,
                "fmus": {n: str(p) for n, p in self.paths.items()},
                "parameters": self.parameters, "connections": self.connections}
        return Result(data, meta, list(self.log))


def _model_description(path: Path) -> Any:
    """The modelDescription of a co-simulation FMU of FMI 2.0 or 3.0; ``MasterError`` otherwise."""
    md = read_model_description(str(path))
    if md.coSimulation is None:
        raise MasterError(f"{path}: not a co-simulation FMU")
    if md.fmiVersion not in ("2.0", "3.0"):
        raise MasterError(f"{path}: FMI {md.fmiVersion} is not supported by this master (2.0, 3.0)")
    return md


def _step_count(start_time: float, stop_time: float, step_size: float, record_every: int) -> int:
    """The number of communication steps of a run; ``MasterError`` for arguments that give none."""
    if not (isinstance(record_every, int) and record_every >= 1):
        raise MasterError(f"record_every = {record_every!r} must be a positive integer")
    if not (step_size > 0 and math.isfinite(step_size)):
        raise MasterError(f"step size {step_size!r} must be a positive number")
    span = stop_time - start_time
    n_steps = round(span / step_size)
    if n_steps < 1 or abs(n_steps * step_size - span) > 1e-9 * max(1.0, abs(span)):
        raise MasterError(f"stop - start = {span:g} s is not a positive whole multiple of "
                          f"the step size {step_size:g} s")
    return n_steps


class _CallFailed(Exception):
    """An FMU call failed: in which instance (or the exchange), at what time, in which stage."""

    def __init__(self, instance: str, t: float, phase: str, cause: FMICallException) -> None:
        super().__init__(instance, t, phase, cause)
        self.instance, self.t, self.phase, self.cause = instance, t, phase, cause


class _Interrupted(Exception):
    """The run was interrupted (Ctrl-C) at communication point ``t``."""

    def __init__(self, t: float) -> None:
        super().__init__(t)
        self.t = t


class _Recorder:
    """The rows of every ``record_every``-th communication point (and the last), preallocated."""

    def __init__(self, columns: list[str], n_steps: int, record_every: int) -> None:
        self.columns = columns
        self.n_steps, self.every = n_steps, record_every
        self.buffer = np.empty((recorded_rows(n_steps, record_every), len(columns)))
        self.count = 0

    def record(self, k: int, t: float, values: np.ndarray) -> None:
        """Keep ``(t, values)`` if communication point ``k`` is recorded."""
        if k % self.every == 0 or k == self.n_steps:
            self.buffer[self.count, 0] = t
            self.buffer[self.count, 1:] = values
            self.count += 1

    def rows(self) -> np.ndarray:
        return self.buffer[:self.count]


def recorded_rows(n_steps: int, record_every: int) -> int:
    """Rows of a run of ``n_steps`` steps: points 0, ``record_every``, ... and the last."""
    return n_steps // record_every + 1 + (n_steps % record_every != 0)


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation now (Linux ``MemAvailable``), or ``None``."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def memory_problem(n_steps: int, record_every: int, columns: int, timers: int,
                   available: int | None) -> str | None:
    """Why a run cannot keep its results in memory, or ``None``.

    Estimate [bytes]: ``8 (rows columns + timers n_steps)``, the record buffer
    (one float64 per value of each recorded row; the results are a view of
    it) and the per-call timings.  Refused above half of ``available`` (the
    master, the FMUs and writing the results need the rest); the message
    names the smallest ``record_every`` that fits.
    """
    if available is None:
        return None
    budget = available // 2
    timing_bytes = 8 * timers * n_steps

    def need(every: int) -> int:
        return 8 * recorded_rows(n_steps, every) * columns + timing_bytes

    if need(record_every) <= budget:
        return None
    gib = 2 ** 30
    what = (f"recording {recorded_rows(n_steps, record_every)} communication points of {columns} "
            f"values{' and the time of every call' if timers else ''} needs "
            f"{need(record_every) / gib:.1f} GiB of memory, more than half of the "
            f"{available / gib:.1f} GiB available")
    if need(n_steps) > budget:
        return f"{what}: the time of every call alone does not fit; shorten the run"
    low, high = record_every, n_steps  # need() falls with record_every: the smallest that fits
    while low < high:
        mid = (low + high) // 2
        low, high = (low, mid) if need(mid) <= budget else (mid + 1, high)
    return (f"{what}: record one point in {low} (record_every = {low}, --record-every {low} on "
            f"the command line: {need(low) / gib:.2g} GiB), or shorten the run")


class _InterruptFlag:
    """Turns SIGINT into a flag checked between steps.

    A KeyboardInterrupt raised inside an FMU callback would surface as
    fmi2Fatal from a pythonfmu FMU (its Python code runs in this interpreter),
    so during a run Ctrl-C only sets a flag; the loop stops at the next
    communication point and the results so far are kept.
    """

    def __init__(self) -> None:
        self.is_set = False
        self._previous = None
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)

    def _handle(self, signum, frame) -> None:
        self.is_set = True

    def restore(self) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None


class _ExchangePlan:
    """Precomputed batches for the exchange at each communication point."""

    def __init__(self, sim: CoSimulation, instances: dict[str, _Instance]) -> None:
        self.sim = sim
        self.instances = instances
        self.order = sim.order
        self.record_names: list[str] = [*sim.sources]
        out_index: dict[str, int] = {name: i for i, name in enumerate(sim.sources)}
        self.reads: dict[str, list[fmi_direct.Batch]] = {}
        for name in self.order:
            by_type: dict[str, tuple[list[int], list[int]]] = {}
            for v in instances[name].outputs:
                if not instances[name].exchangeable(v.type):
                    continue  # String (and Binary, Clock) outputs are not recorded
                out_index[f"{name}.{v.name}"] = len(self.record_names)
                vrs, cols = by_type.setdefault(v.type, ([], []))
                vrs.append(v.valueReference)
                cols.append(len(self.record_names))
                self.record_names.append(f"{name}.{v.name}")
            self.reads[name] = [instances[name].batch(True, t, vrs, cols)
                                for t, (vrs, cols) in by_type.items()]
        inputs: dict[str, dict[str, tuple[list[int], list[int]]]] = {}
        for src, dst in sim.connections:
            inst_name, _, var = dst.partition(".")
            v = instances[inst_name].variables[var]
            if not instances[inst_name].exchangeable(v.type) or src not in out_index:
                raise MasterError(f"connection {src} -> {dst}: only numeric and Boolean "
                                  f"values can be exchanged")
            vrs, cols = inputs.setdefault(inst_name, {}).setdefault(v.type, ([], []))
            vrs.append(v.valueReference)
            cols.append(out_index[src])
        self.writes = {name: [instances[name].batch(False, t, vrs, cols)
                              for t, (vrs, cols) in groups.items()]
                       for name, groups in inputs.items()}
        self.sources_of = {name: [] for name in self.order}
        for src, dst in sim.connections:
            inst, dst_inst = src.partition(".")[0], dst.partition(".")[0]
            if inst in instances and inst not in self.sources_of[dst_inst]:
                self.sources_of[dst_inst].append(inst)
        self.values = np.zeros(len(self.record_names))
        self.source_items = list(enumerate(sim.sources.values()))
        self.schedule = self._schedule()
        self._timed: list[tuple[Callable[[np.ndarray], None], np.ndarray]] = []

    def _schedule(self) -> list[tuple[str, Callable[[np.ndarray], None]]]:
        """The exchange's get/set calls in order, with the instance each one calls (the same
        at every communication point)."""
        ops: list[tuple[str, Callable[[np.ndarray], None]]] = []

        def read(name: str) -> None:
            ops.extend((name, batch.get) for batch in self.reads[name])

        def write(name: str) -> None:
            ops.extend((name, batch.set) for batch in self.writes.get(name, ()))

        if self.sim.algorithm == "jacobi":
            for name in self.order:
                read(name)
            for name in self.order:
                write(name)
            return ops
        # Gauss-Seidel: an instance's inputs come from the freshest outputs of its sources.
        fresh: set[str] = set()
        for name in self.order:
            for src in self.sources_of[name]:
                if src not in fresh:
                    read(src)
                    fresh.add(src)
            write(name)
            if self.instances[name].feedthrough:
                fresh.discard(name)
        for name in self.order:
            if name not in fresh:
                read(name)
        return ops

    def time_calls(self, points: int) -> dict[str, np.ndarray]:
        """Arrays ``exchange.<instance>`` of ``points`` entries that :meth:`exchange` fills with
        the wall time of each instance's calls when given the point's index."""
        timers = {name: np.zeros(points) for name in dict.fromkeys(n for n, _ in self.schedule)}
        self._timed = [(op, timers[name]) for name, op in self.schedule]
        return {f"exchange.{name}": timer for name, timer in timers.items()}

    def exchange(self, t: float, k: int | None = None) -> np.ndarray:
        """Set the sources at ``t`` and make the calls of the schedule; with ``k`` (after
        :meth:`time_calls`), each instance's share of the time goes to entry ``k``."""
        values = self.values
        for i, f in self.source_items:
            values[i] = f(t)
        if k is None:
            for _, op in self.schedule:
                op(values)
            return values
        clock = _time.perf_counter
        t0 = clock()
        for op, timer in self._timed:
            op(values)
            t1 = clock()
            timer[k] += t1 - t0
            t0 = t1
        return values
