"""Progress display on tqdm: of one long run (simulated seconds) and of a batch of runs."""
from __future__ import annotations

import contextlib
import sys
from typing import Callable, Iterator, TextIO

from tqdm import tqdm

#: A bar appears only when a run has taken longer than this [s].
SHOW_AFTER_S = 3.0
#: Smallest time between two redraws of the runs bar on a terminal [s].
TTY_INTERVAL_S = 0.5
#: Smallest time between two runs-bar lines written to a file or a pipe (a log, CI) [s].
LOG_INTERVAL_S = 30.0


@contextlib.contextmanager
def progress_bar(total_time: float, label: str) -> Iterator[Callable[[int, int], None]]:
    """A ``progress(k, n)`` callback showing simulated seconds done, for :meth:`CoSimulation.run`."""
    bar = tqdm(total=round(total_time, 6), desc=label, unit="sim-s", delay=SHOW_AFTER_S,
               bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} sim-s "
                          "[{elapsed}<{remaining}]", leave=False)
    last = [0]

    def update(k: int, n: int) -> None:
        if k - last[0] >= max(1, n // 200) or k == n:
            bar.update((k - last[0]) * total_time / n)
            last[0] = k

    try:
        yield update
    finally:
        bar.close()


class RunsProgress:
    """Runs done of ``total``, those not ok by status, elapsed and estimated remaining time.

    Call :meth:`update` whenever a run finishes, :meth:`refresh` from time to
    time (it redraws the elapsed time at most every :data:`TTY_INTERVAL_S`, or
    :data:`LOG_INTERVAL_S` when ``stream`` is not a terminal), and :meth:`close`
    at the end.  tqdm estimates the remaining time from the mean time per run so far.
    """

    def __init__(self, total: int, label: str = "runs", stream: TextIO | None = None) -> None:
        stream = sys.stderr if stream is None else stream
        tty = bool(getattr(stream, "isatty", lambda: False)())
        self.counts: dict[str, int] = {}  # runs by status other than ok
        self._bar = tqdm(total=total, desc=label, unit="run", file=stream, dynamic_ncols=tty,
                         mininterval=TTY_INTERVAL_S if tty else LOG_INTERVAL_S,
                         bar_format="{desc}: {n}/{total} done{postfix} [{elapsed}<{remaining}]")

    def update(self, status: str) -> None:
        """A run finished with ``status`` (``ok``, ``diverged``, ``failed``)."""
        if status != "ok":
            self.counts[status] = self.counts.get(status, 0) + 1
            self._bar.set_postfix_str(", ".join(f"{n} {s}" for s, n in sorted(self.counts.items())),
                                      refresh=False)
        self._bar.update(1)

    def refresh(self) -> None:
        self._bar.update(0)  # redraws only once the interval has passed

    def close(self) -> None:
        self._bar.close()
