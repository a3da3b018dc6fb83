"""Schemas of FMU states: what a state from outside must look like, field by field.

``fmi*DeSerializeFMUstate`` receives bytes from the host; :mod:`fmu_common.state_codec`
decodes them into a tree without running code, and a schema then checks every
field of that tree (types, finiteness, ranges, array dtypes and shapes) before
any of it reaches an instance.  Each class that makes a state declares its
schema next to its ``get_state`` (for example ``AdaptiveController.state_schema``),
usually built from the state of a fresh object with :func:`like`, so the schema
and the state cannot drift apart.

A schema is a callable ``schema(value, where) -> str | None``: ``None`` if
``value`` fits, else a message naming the field (``where``, e.g.
``core.controller.W``) and what was expected.
"""
from __future__ import annotations

import math
import numbers
from typing import Any, Callable, Mapping

import numpy as np

Schema = Callable[[Any, str], "str | None"]


def _real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def real(value: Any, where: str) -> str | None:
    """Any real number (NaN and infinities included: a rejected round's loss is NaN)."""
    return None if _real(value) else f"{where} = {value!r} is not a number"


def finite(value: Any, where: str) -> str | None:
    """A finite real number (times, states)."""
    return None if _real(value) and math.isfinite(value) else f"{where} = {value!r} is not a finite number"


def integer(low: int | None = None, high: int | None = None) -> Schema:
    """An int in ``[low, high]`` (either bound may be open)."""
    def check(value: Any, where: str) -> str | None:
        if not isinstance(value, numbers.Integral) or isinstance(value, (bool, np.bool_)):
            return f"{where} = {value!r} is not an integer"
        if (low is not None and value < low) or (high is not None and value > high):
            return f"{where} = {value!r} is outside [{low}, {high}]"
        return None
    return check


def boolean(value: Any, where: str) -> str | None:
    return None if isinstance(value, bool) else f"{where} = {value!r} is not a bool"


def text(value: Any, where: str) -> str | None:
    return None if isinstance(value, str) else f"{where} = {value!r} is not a string"


def none(value: Any, where: str) -> str | None:
    return None if value is None else f"{where} = {value!r} is not None"


def any_record(value: Any, where: str) -> str | None:
    """A dict (whose fields another schema checks)."""
    return None if isinstance(value, dict) else f"{where} is not a record"


def optional(schema: Schema) -> Schema:
    """``None`` or what ``schema`` accepts."""
    return lambda value, where: None if value is None else schema(value, where)


def equal(expected: Any) -> Schema:
    """Exactly ``expected`` (a format version, an architecture)."""
    return lambda value, where: None if value == expected else f"{where} = {value!r} is not {expected!r}"


def array(dtype: str, shape: tuple[int | None, ...]) -> Schema:
    """A numpy array of ``dtype`` and ``shape`` (``None``: any length along that axis)."""
    def check(value: Any, where: str) -> str | None:
        if not isinstance(value, np.ndarray) or value.dtype.name != dtype or value.ndim != len(shape) \
                or any(n is not None and n != m for n, m in zip(shape, value.shape)):
            got = (f"{value.dtype.name} array of shape {value.shape}" if isinstance(value, np.ndarray)
                   else type(value).__name__)
            return f"{where} is a {got}, not a {dtype} array of shape {shape}"
        return None
    return check


def items(*schemas: Schema) -> Schema:
    """A list of exactly ``len(schemas)`` items, each checked by its schema."""
    def check(value: Any, where: str) -> str | None:
        if not isinstance(value, list) or len(value) != len(schemas):
            return f"{where} is not a list of {len(schemas)} items"
        for i, (schema, item) in enumerate(zip(schemas, value)):
            problem = schema(item, f"{where}[{i}]")
            if problem is not None:
                return problem
        return None
    return check


def list_of(schema: Schema, lengths: tuple[int, ...] | None = None) -> Schema:
    """A list (of one of the ``lengths``, if given) whose every item ``schema`` accepts."""
    def check(value: Any, where: str) -> str | None:
        if not isinstance(value, list):
            return f"{where} is not a list"
        if lengths is not None and len(value) not in lengths:
            return f"{where} holds {len(value)} items, not {' or '.join(map(str, lengths))}"
        for i, item in enumerate(value):
            problem = schema(item, f"{where}[{i}]")
            if problem is not None:
                return problem
        return None
    return check


def record(fields: Mapping[str, Schema]) -> Schema:
    """A dict with exactly the keys of ``fields``, each value checked by its schema."""
    def check(value: Any, where: str) -> str | None:
        if not isinstance(value, dict):
            return f"{where} is not a record"
        if set(value) != set(fields):
            missing, extra = sorted(set(fields) - set(value)), sorted(map(str, set(value) - set(fields)))
            return (f"{where} does not have the fields expected (missing: {', '.join(missing) or 'none'}; "
                    f"unexpected: {', '.join(extra) or 'none'})")
        for key, schema in fields.items():
            problem = schema(value[key], f"{where}.{key}")
            if problem is not None:
                return problem
        return None
    return check


def like(template: Any) -> Schema:
    """The schema of trees made like ``template`` (a fresh object's state): the same keys,
    list lengths, array dtypes and shapes, a number where it has a float, an int where it
    has an int, and so on."""
    if isinstance(template, np.ndarray):
        return array(template.dtype.name, template.shape)
    if isinstance(template, dict):
        return record({k: like(v) for k, v in template.items()})
    if isinstance(template, (list, tuple)):
        return items(*(like(v) for v in template))
    if isinstance(template, (bool, np.bool_)):
        return boolean
    if isinstance(template, numbers.Integral):
        return integer()
    if isinstance(template, numbers.Real):
        return real
    if isinstance(template, str):
        return text
    if template is None:
        return none
    raise TypeError(f"no schema for {type(template).__name__}")
