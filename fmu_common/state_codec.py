"""Safe, exact serialisation of FMU states.

An FMU state is a tree of ``dict`` (string keys), ``list``, ``str``, ``int``,
``float``, ``bool``, ``None`` and numpy arrays.  It is encoded as JSON, with
arrays stored as their raw bytes (base64) plus dtype and shape, so floats
round-trip bit for bit.  Decoding never executes code (no pickle), which
matters because ``fmi2DeSerializeFMUstate`` receives bytes from the host.
"""
from __future__ import annotations

import base64
import copy
import json
from typing import Any

import numpy as np

from .errors import SdmracError

_MAGIC = "sdmrac-fmu-state/1"
_ALLOWED_DTYPES = {"float64", "float32", "int64", "int32", "uint8", "uint32", "uint64", "bool"}


class StateFormatError(SdmracError, ValueError):
    """The bytes are not a state written by :func:`encode_state`."""


def _encode(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.name not in _ALLOWED_DTYPES:
            raise TypeError(f"array dtype {obj.dtype} cannot be stored in an FMU state")
        return {"__ndarray__": base64.b64encode(np.ascontiguousarray(obj).tobytes()).decode("ascii"),
                "dtype": obj.dtype.name, "shape": list(obj.shape)}
    if isinstance(obj, dict):
        if "__ndarray__" in obj:
            raise TypeError("key '__ndarray__' is reserved")
        return {str(k): _encode(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_encode(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if obj is None or isinstance(obj, (str, int, float, bool)):
        return obj
    raise TypeError(f"{type(obj).__name__} cannot be stored in an FMU state")


def _decode(obj: Any) -> Any:
    if isinstance(obj, dict):
        if "__ndarray__" in obj:
            dtype = obj.get("dtype")
            if dtype not in _ALLOWED_DTYPES:
                raise StateFormatError(f"array dtype {dtype!r} is not allowed")
            raw = base64.b64decode(obj["__ndarray__"], validate=True)
            shape = tuple(int(s) for s in obj["shape"])
            arr = np.frombuffer(raw, dtype=dtype)
            if arr.size != int(np.prod(shape)):
                raise StateFormatError("array size does not match its shape")
            return arr.reshape(shape).copy()
        return {k: _decode(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_decode(v) for v in obj]
    return obj


def encode_state(state: dict[str, Any]) -> bytes:
    """Serialise a state tree to bytes."""
    return json.dumps({"format": _MAGIC, "state": _encode(state)}, separators=(",", ":")).encode()


def decode_state(data: bytes) -> dict[str, Any]:
    """Inverse of :func:`encode_state`; raises :class:`StateFormatError` on foreign bytes."""
    try:
        doc = json.loads(bytes(data).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StateFormatError(f"not an FMU state of this project: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != _MAGIC:
        raise StateFormatError("not an FMU state of this project (missing format tag)")
    try:
        return _decode(doc["state"])
    except (KeyError, TypeError, ValueError) as exc:
        raise StateFormatError(f"corrupt FMU state: {exc}") from None


def snapshot(state: dict[str, Any]) -> dict[str, Any]:
    """A deep copy, so a saved state is not changed by later steps."""
    return copy.deepcopy(state)
