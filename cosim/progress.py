"""Progress display for long runs (tqdm; appears only after a few seconds)."""
from __future__ import annotations

import contextlib
from typing import Callable, Iterator

from tqdm import tqdm

#: A bar appears only when a run has taken longer than this [s].
SHOW_AFTER_S = 3.0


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
