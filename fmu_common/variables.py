"""Declarative description of FMU variables, shared by the FMUs and the tools.

Every FMU of the project lists its interface as a tuple of :class:`Variable`
records.  The same records produce the modelDescription (with units, ranges
and dependencies), drive input and parameter validation in the slaves, and
are what the master, the SSP export and the documentation read.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Any

#: Unit definitions (FMI 2.0 and 3.0 alike): unit name -> SI base-unit exponents.
UNITS: dict[str, dict[str, int]] = {
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "rad/s3": {"rad": 1, "s": -3},
    "s": {"s": 1},
    "1/s": {"s": -1},
    "1/s2": {"s": -2},
}

TYPES = ("Real", "Integer", "Boolean", "String")
CAUSALITIES = ("parameter", "calculatedParameter", "input", "output", "local")


@dataclass(frozen=True)
class Variable:
    """One FMU variable.

    ``depends_on`` lists, for an output, the inputs it depends on directly
    (within the same communication point); ``()`` means no direct feedthrough.
    ``initial_depends_on`` lists the inputs and parameters its value at
    initialisation depends on (the modelDescription's ``InitialUnknowns``);
    ``None`` means ``depends_on`` and every parameter of the FMU.

    ``choices`` names the values of a choice: an Integer variable whose value
    is the code of a name, its position in ``choices`` (``min`` 0, ``max``
    ``len(choices) - 1``); :meth:`code_of` and :meth:`name_of` convert.  Names
    are what users type; codes are what every FMI host can set (see
    docs/fmu-reference.md).  A String variable with ``choices`` (the settings of
    :mod:`fmu_controller.config`) takes the names themselves.
    """

    name: str
    type: str
    causality: str
    description: str
    start: Any = None
    unit: str | None = None
    min: float | None = None
    max: float | None = None
    variability: str | None = None
    initial: str | None = None
    depends_on: tuple[str, ...] = ()
    choices: tuple[str, ...] = field(default=())
    initial_depends_on: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if self.type not in TYPES:
            raise ValueError(f"{self.name}: unknown type {self.type!r}")
        if self.causality not in CAUSALITIES:
            raise ValueError(f"{self.name}: unknown causality {self.causality!r}")
        if self.unit is not None and self.unit not in UNITS:
            raise ValueError(f"{self.name}: unit {self.unit!r} has no definition")
        if self.choices and self.type not in ("Integer", "String"):
            raise ValueError(f"{self.name}: choices need an Integer (or String) variable")
        if self.choices and self.type == "Integer" and (self.min, self.max) != (0, len(self.choices) - 1):
            raise ValueError(f"{self.name}: the codes of its choices are 0..{len(self.choices) - 1}; "
                             f"declare min=0, max={len(self.choices) - 1}")

    @property
    def choices_text(self) -> str:
        """``"0 = baseline, 1 = mrac, ..."``: the codes of a choice, for descriptions and messages."""
        return ", ".join(f"{code} = {name}" for code, name in enumerate(self.choices))

    def code_of(self, name: str) -> int:
        """The code of choice ``name``; ``ValueError`` listing the choices for another name."""
        try:
            return self.choices.index(name)
        except ValueError:
            raise ValueError(f"{self.name} = {name!r} is not valid; expected one of "
                             f"{', '.join(self.choices)}") from None

    def name_of(self, code: int) -> str:
        """The choice of ``code``; ``ValueError`` naming the codes for another value (the
        message :meth:`check` gives)."""
        problem = self.check(code)
        if problem is None and not isinstance(code, numbers.Integral):
            problem = f"{self.name} = {code!r} is not an integer; valid range {self.range_text}"
        if problem is not None:
            raise ValueError(problem)
        return self.choices[int(code)]

    @property
    def effective_variability(self) -> str:
        """Variability as written to the modelDescription."""
        if self.variability is not None:
            return self.variability
        if self.causality in ("parameter", "calculatedParameter"):
            return "fixed"
        if self.type == "Real":
            return "continuous"
        return "discrete"

    @property
    def range_text(self) -> str:
        """Human-readable valid range, used in error messages."""
        if self.choices and self.type == "String":
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.choices:
            return f"one of the codes {self.choices_text}"

        def number(x: float) -> str:  # integers in full: [0, 2147483647], not [0, 2.14748e+09]
            return str(int(x)) if self.type == "Integer" else f"{x:g}"

        lo = "-inf" if self.min is None else number(self.min)
        hi = "inf" if self.max is None else number(self.max)
        return f"[{lo}, {hi}]"

    def check(self, value: Any) -> str | None:
        """Return a one-line problem description if ``value`` is not valid, else ``None``."""
        if type(value) is float and self.type == "Real" and value - value == 0.0:
            # The per-step path (every input at every step): a finite float within range.
            if (self.min is None or value >= self.min) and (self.max is None or value <= self.max):
                return None
        if self.type == "String":
            if not isinstance(value, str):
                return f"{self.name} = {value!r} is not a string"
            if self.choices and value not in self.choices:
                return f"{self.name} = {value!r} is not valid; expected {self.range_text}"
            return None
        if self.type == "Boolean":
            return None
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            kind = "an integer" if self.type == "Integer" else "a number"
            return f"{self.name} = {value!r} is not {kind}; valid range {self.range_text}"
        if isinstance(value, float) and not math.isfinite(value):
            return f"{self.name} = {value!r} is not finite; valid range {self.range_text}"
        if (self.min is not None and value < self.min) or (self.max is not None and value > self.max):
            return f"{self.name} = {value!r} is out of range; valid range {self.range_text}"
        return None


def by_name(variables: tuple[Variable, ...]) -> dict[str, Variable]:
    """Index a variable list by name."""
    return {v.name: v for v in variables}


def initial_dependencies(output: Variable, variables: tuple[Variable, ...]) -> tuple[str, ...]:
    """What ``output`` depends on at initialisation (the knowns of its ``InitialUnknowns``
    entry: inputs and parameters, which have ``initial = exact``), in the order of
    ``variables``: its ``initial_depends_on``, else its ``depends_on`` and every parameter."""
    declared = output.initial_depends_on
    if declared is None:
        declared = (*output.depends_on, *(v.name for v in variables if v.causality == "parameter"))
    known = {v.name: v for v in variables if v.causality in ("input", "parameter")}
    unknown = [name for name in declared if name not in known]
    if unknown:
        raise ValueError(f"{output.name}: initial dependencies {unknown} are not inputs or parameters")
    wanted = set(declared)
    return tuple(v.name for v in variables if v.name in wanted)
