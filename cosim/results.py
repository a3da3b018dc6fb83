"""Writing and reading results: CSV plus a JSON metadata file, always written atomically.

Atomic means write to a temporary file in the same folder, flush it to disk,
then rename over the final name, so a crash never leaves a truncated file
that looks complete.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any, BinaryIO, Iterator

import numpy as np

#: Rows of a CSV formatted at a time (the text of a whole long run is never in memory).
_CSV_CHUNK = 65536


@contextlib.contextmanager
def atomic_file(path: str | Path) -> Iterator[BinaryIO]:
    """A binary file that becomes ``path`` when the block ends without an exception."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; results are ordinary files
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    with atomic_file(path) as f:
        f.write(data)
    return Path(path)


def folder_problem(folder: str | Path) -> str | None:
    """Why results cannot be written into ``folder``, or ``None``; nothing is left behind.

    Checked by doing it: a file is written in the folder (or, if it does not
    exist yet, a folder made in its deepest existing parent) and removed, so a
    path under a regular file, a folder without write permission and an
    immutable one all show up before a run, not after it.
    """
    folder = Path(folder).absolute()
    existing = next(p for p in (folder, *folder.parents) if p.exists())
    if not existing.is_dir():
        return f"{existing} is a file, not a folder"
    try:
        if existing == folder:
            with tempfile.TemporaryFile(dir=folder):
                pass
        else:
            os.rmdir(tempfile.mkdtemp(dir=existing))
    except OSError as exc:
        where = folder if existing == folder else f"{folder} in {existing}"
        return f"cannot write into {where}: {exc.strerror or exc}"
    return None


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def write_csv(path: str | Path, data: np.ndarray) -> Path:
    """Write a structured array as CSV with a header line of column names, atomically, a chunk
    of rows at a time."""
    with atomic_file(path) as f:
        f.write((",".join(data.dtype.names) + "\n").encode())
        for start in range(0, len(data), _CSV_CHUNK):
            chunk = data[start:start + _CSV_CHUNK]
            text = io.StringIO()
            np.savetxt(text, np.column_stack([chunk[c] for c in data.dtype.names]), delimiter=",",
                       fmt="%.17g")
            f.write(text.getvalue().encode())
    return Path(path)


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
