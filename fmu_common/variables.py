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
    ``choices`` restricts a String parameter to a set of names.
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

    def __post_init__(self) -> None:
        if self.type not in TYPES:
            raise ValueError(f"{self.name}: unknown type {self.type!r}")
        if self.causality not in CAUSALITIES:
            raise ValueError(f"{self.name}: unknown causality {self.causality!r}")
        if self.unit is not None and self.unit not in UNITS:
            raise ValueError(f"{self.name}: unit {self.unit!r} has no definition")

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
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        def number(x: float) -> str:  # integers in full: [0, 2147483647], not [0, 2.14748e+09]
            return str(int(x)) if self.type == "Integer" else f"{x:g}"

        lo = "-inf" if self.min is None else number(self.min)
        hi = "inf" if self.max is None else number(self.max)
        return f"[{lo}, {hi}]"

    def check(self, value: Any) -> str | None:
        """Return a one-line problem description if ``value`` is not valid, else ``None``."""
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
