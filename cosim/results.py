"""Writing and reading results: CSV plus a JSON metadata file, always written atomically.

Atomic means write to a temporary file in the same folder, flush it to disk,
then rename over the final name, so a crash never leaves a truncated file
that looks complete.
"""
from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; results are ordinary files
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def write_csv(path: str | Path, data: np.ndarray) -> Path:
    """Write a structured array as CSV with a header line of column names."""
    buf = io.StringIO()
    buf.write(",".join(data.dtype.names) + "\n")
    if len(data):
        matrix = np.column_stack([data[c] for c in data.dtype.names])
        np.savetxt(buf, matrix, delimiter=",", fmt="%.17g")
    return atomic_write_text(path, buf.getvalue())


def read_csv(path: str | Path) -> np.ndarray:
    """Read a CSV written by :func:`write_csv` back into a structured array."""
    with open(path) as f:
        names = f.readline().strip().split(",")
        matrix = np.loadtxt(f, delimiter=",", ndmin=2)
    data = np.zeros(matrix.shape[0], dtype=[(n, "f8") for n in names])
    for i, n in enumerate(names):
        data[n] = matrix[:, i]
    return data


def write_json(path: str | Path, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_jsonable) + "\n")


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
