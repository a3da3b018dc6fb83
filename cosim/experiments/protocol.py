"""The experiments' default protocol: seeds and tuning grids, in one light module.

The designs (:class:`~cosim.experiments.paper.PaperDesign`,
:class:`~cosim.experiments.compare.CompareDesign`) take their defaults from
here, and so does the help of the ``sdmrac paper`` / ``sdmrac compare``
options, without importing the experiments' heavier modules.
"""
from __future__ import annotations

from typing import Any

#: Evaluation seeds 0..N-1 of the random modes (paper and comparison).
SEEDS = 5
#: Seeds of the comparison's tuning runs; the evaluation uses 0..N-1, so N must stay below them.
TUNING_SEEDS: tuple[int, ...] = (100, 101)
#: Adaptation rates tried for every adaptive mode, smallest first (ties go to the first).
GAMMAS: tuple[float, ...] = (1.0, 3.0, 10.0, 30.0, 100.0)
#: Learning parameters tried for the deep modes (their full product, with every Gamma).
LEARNING_GRID: dict[str, tuple[Any, ...]] = {"learning_rate": (0.0003, 0.001), "train_steps": (30, 100)}
#: Largest mean chatter a tuned point may have on the tuning set [rad/s^2 per step].
CHATTER_BOUND = 0.04


def listed(values: tuple[Any, ...]) -> str:
    """``1,3,10``: a grid as the command line writes it."""
    return ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in values)
