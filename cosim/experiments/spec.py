"""What one run of an experiment is: :class:`RunSpec`, and its stable file key.

A spec names everything that determines a run's numbers: the controller mode
and seed, the scenario, the communication step, the master's exchange order,
the horizon, and parameter overrides for the controller and the plant.  Its
:attr:`RunSpec.key` (readable prefix + hash of all fields) names the run's
file, so the same spec always maps to the same file and a sweep can resume.

Names are checked here (unknown modes, scenarios or parameters are a
:class:`SpecError`), values against their ranges are not: an out-of-range
value such as ``Gamma = -1`` is refused by the controller FMU at
initialisation, which makes that one run fail (and be recorded as failed)
while the others of a sweep go on.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass
from typing import Any, Mapping

from fmu_common.errors import SdmracError
from fmu_common.scenarios import SCENARIOS
from fmu_controller.config import ControllerConfig
from fmu_controller.modes import MODES
from fmu_plant.wing_rock import PAPER_WEIGHTS

from ..master import ALGORITHMS
from ..names import CONTROLLER_PARAMETERS, PLANT_PARAMETERS, unknown_names
from ..system import step_problem

#: Controller parameters that are fields of the spec itself, not overrides.
_SPEC_FIELDS = ("mode", "seed")

_CONTROLLER_TYPES = {n: v.type for n, v in CONTROLLER_PARAMETERS.items() if n not in _SPEC_FIELDS}
_PLANT_TYPES = {n: v.type for n, v in PLANT_PARAMETERS.items()}
_PLANT_WEIGHTS = tuple(f"W{i}" for i in range(len(PAPER_WEIGHTS)))

Overrides = tuple[tuple[str, Any], ...]


class SpecError(SdmracError, ValueError):
    """A run specification names something unknown or has a value of the wrong kind."""


def _canonical(where: str, types: Mapping[str, str], values: Mapping[str, Any]) -> Overrides:
    """Overrides as a sorted tuple, each value cast to its parameter's type.

    Casting makes ``Gamma = 10`` and ``Gamma = 10.0`` the same spec (and key).
    """
    problem = unknown_names(where, values, types)
    if problem:
        raise SpecError(f"{problem}; known: {', '.join(sorted(types))}")
    out = []
    for name in sorted(values):
        value, type_ = values[name], types[name]
        if type_ == "String":
            ok = isinstance(value, str)
        elif type_ == "Integer":
            ok = isinstance(value, int) and not isinstance(value, bool)
        else:  # Real
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            value = float(value) if ok else value
        if not ok:
            kind = {"String": "a string", "Integer": "an integer"}.get(type_, "a number")
            raise SpecError(f"{where} parameter {name} = {value!r} must be {kind}")
        out.append((name, value))
    return tuple(out)


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run.

    ``step_size`` and ``stop_time`` are in s; ``controller`` and ``plant`` are
    sorted ``(name, value)`` overrides of the FMUs' parameters (``mode`` and
    ``seed`` are fields, not overrides); ``W_scale`` multiplies the plant's
    default uncertainty weights ``W0..W5`` (the paper's ``W*``).  Build specs
    with :func:`make_spec`, which resolves the horizon and checks the names.
    """

    mode: str
    seed: int
    scenario: str
    step_size: float
    stop_time: float
    algorithm: str = "gauss-seidel"
    controller: Overrides = ()
    plant: Overrides = ()
    W_scale: float = 1.0

    def as_dict(self) -> dict[str, Any]:
        """Plain fields (overrides as ``{name: value}``), for JSON."""
        d = asdict(self)
        d["controller"] = dict(self.controller)
        d["plant"] = dict(self.plant)
        return d

    @property
    def key(self) -> str:
        """Stable file name: ``MODE-SCENARIO-seedN-`` plus 10 hex digits of SHA-256 over all fields."""
        text = json.dumps(self.as_dict(), sort_keys=True, separators=(",", ":"))
        digest = hashlib.sha256(text.encode("utf-8")).hexdigest()[:10]
        return f"{self.mode}-{self.scenario}-seed{self.seed}-{digest}"

    def controller_values(self) -> dict[str, Any]:
        """Parameter values for the controller FMU."""
        return {"mode": self.mode, "seed": self.seed, **dict(self.controller)}

    def reference_model(self) -> tuple[float, float]:
        """``(omega_n [rad/s], zeta)`` of the controller's reference model in this run."""
        values = dict(self.controller)
        return (float(values.get("omega_n", ControllerConfig.omega_n)),
                float(values.get("zeta", ControllerConfig.zeta)))

    def plant_values(self) -> dict[str, Any]:
        """Parameter values for the plant FMU: scaled ``W0..W5`` (if ``W_scale != 1``) and overrides."""
        values: dict[str, Any] = {}
        if self.W_scale != 1.0:
            values.update((name, self.W_scale * w) for name, w in zip(_PLANT_WEIGHTS, PAPER_WEIGHTS))
        values.update(self.plant)
        return values

    def without_seed(self) -> tuple:
        """Everything but the seed: the configuration that results are averaged over seeds for."""
        return (self.mode, self.scenario, self.step_size, self.stop_time, self.algorithm,
                self.controller, self.plant, self.W_scale)


def make_spec(mode: str, seed: int = 0, scenario: str = "paper", step_size: float = 0.01,
              stop_time: float | None = None, algorithm: str = "gauss-seidel",
              controller: Mapping[str, Any] | None = None, plant: Mapping[str, Any] | None = None,
              W_scale: float = 1.0) -> RunSpec:
    """A checked :class:`RunSpec`; ``stop_time = None`` takes the scenario's horizon [s]."""
    if mode not in MODES:
        raise SpecError(f"unknown mode {mode!r}; known: {', '.join(MODES)}")
    if scenario not in SCENARIOS:
        raise SpecError(f"unknown scenario {scenario!r}; known: {', '.join(SCENARIOS)}")
    if algorithm not in ALGORITHMS:
        raise SpecError(f"unknown algorithm {algorithm!r}; known: {', '.join(ALGORITHMS)}")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise SpecError(f"seed {seed!r} must be a non-negative integer")
    for name, value in (("step_size", step_size), ("W_scale", W_scale)) + (
            (("stop_time", stop_time),) if stop_time is not None else ()):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise SpecError(f"{name} = {value!r} must be a finite number")
    if step_problem(step_size):
        raise SpecError(f"step_size = {step_size!r}: {step_problem(step_size)}")
    controller = dict(controller or {})
    clash = sorted(set(controller) & set(_SPEC_FIELDS))
    if clash:
        raise SpecError(f"{', '.join(clash)}: a field of the run, not a controller parameter override")
    plant = dict(plant or {})
    if W_scale != 1.0 and set(plant) & set(_PLANT_WEIGHTS):
        raise SpecError("give either W_scale or plant weights W0..W5, not both")
    stop = float(SCENARIOS[scenario].stop_time if stop_time is None else stop_time)
    n_steps = round(stop / step_size)
    if n_steps < 1 or abs(n_steps * step_size - stop) > 1e-9 * max(1.0, stop):
        raise SpecError(f"stop_time = {stop:g} s is not a positive whole multiple of the step "
                        f"size {step_size:g} s")
    return RunSpec(mode, seed, scenario, float(step_size), stop, algorithm,
                   _canonical("controller", _CONTROLLER_TYPES, controller),
                   _canonical("plant", _PLANT_TYPES, plant), float(W_scale))
