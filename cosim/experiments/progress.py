"""Progress of a batch of runs: runs done / total, elapsed and estimated remaining time.

On a terminal one line is rewritten in place; otherwise (a log file, CI) a
plain line is printed at most every :data:`LOG_INTERVAL_S` seconds and at the end.
The estimate is ``elapsed / done * (total - done)``: it assumes the remaining
runs take as long on average as the finished ones.
"""
from __future__ import annotations

import sys
import time
from typing import TextIO

#: Smallest time between two plain (non-terminal) progress lines [s].
LOG_INTERVAL_S = 30.0
#: Smallest time between two rewrites of the terminal line [s].
TTY_INTERVAL_S = 0.5


def format_duration(seconds: float) -> str:
    """``75.4`` -> ``"1:15"``, ``3725`` -> ``"1:02:05"``."""
    s = int(round(seconds))
    h, rest = divmod(s, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class ProgressLine:
    """Reports ``done/total`` runs; call :meth:`update` whenever a run finishes and
    :meth:`refresh` from time to time, :meth:`close` at the end."""

    def __init__(self, total: int, label: str = "runs", stream: TextIO | None = None) -> None:
        self.total = total
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.done = 0
        self.counts: dict[str, int] = {}  # runs by status other than ok
        self.started = time.perf_counter()
        self._last_write = -float("inf")

    def update(self, status: str) -> None:
        """A run finished with ``status`` (``ok``, ``diverged``, ``failed``)."""
        self.done += 1
        if status != "ok":
            self.counts[status] = self.counts.get(status, 0) + 1
        self.refresh(force=self.done == self.total)

    def text(self) -> str:
        elapsed = time.perf_counter() - self.started
        parts = [f"{self.label}: {self.done}/{self.total} done"]
        parts += [f"{n} {status}" for status, n in sorted(self.counts.items())]
        parts.append(f"elapsed {format_duration(elapsed)}")
        if 0 < self.done < self.total:
            parts.append(f"remaining ~{format_duration(elapsed / self.done * (self.total - self.done))}")
        return ", ".join(parts)

    def refresh(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self._last_write < (TTY_INTERVAL_S if self.tty else LOG_INTERVAL_S):
            return
        self._last_write = now
        if self.tty:
            self.stream.write("\r\033[K" + self.text())
        else:
            self.stream.write(self.text() + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self._last_write > -float("inf"):
            self.stream.write("\n")
            self.stream.flush()
