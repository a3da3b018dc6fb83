"""A run that stops because the plant refused to leave its validity bound is a divergence (a
result); any other refusal is a failure."""
from __future__ import annotations

import numpy as np
import pytest

from cosim.experiments.divergence import Divergence, divergence, outcome_lines
from cosim.master import LogRecord
from fmu_plant.plant_behaviour import BOUND

H = 0.01
BOUND_REFUSAL = ("step at t = 12.34 s refused: state phi = 10.1 rad, p = 27 rad/s leaves the model's "
                 f"validity bound {BOUND} (delta_a = -80)")


def _rows(t_last: float = 12.34) -> np.ndarray:
    data = np.zeros(3, dtype=[("time", "f8")])
    data["time"] = [t_last - 2 * H, t_last - H, t_last]
    return data


def test_a_refusal_for_the_bound_is_a_divergence_at_the_end_of_that_step():
    log = [LogRecord("plant", "info", "", "started"), LogRecord("plant", "discard", "", BOUND_REFUSAL)]
    d = divergence(log, _rows(), H)
    assert d.time_s == pytest.approx(12.35, abs=1e-12) and d.bound == BOUND == "|phi| <= 10 rad, |p| <= 100 rad/s"
    assert d.message == BOUND_REFUSAL
    assert d.describe() == f"diverged at t = 12.35 s: {BOUND_REFUSAL}"


@pytest.mark.parametrize("log", [
    [],
    [LogRecord("plant", "discard", "", "step at t = 0 s refused: communication step size 50.0 s is not valid")],
    [LogRecord("controller", "discard", "", BOUND_REFUSAL)],  # only the plant's refusal counts
    [LogRecord("plant", "warning", "", BOUND_REFUSAL)],
])
def test_any_other_stop_is_a_failure(log):
    assert divergence(log, _rows(), H) is None


def test_no_rows_is_a_failure():
    assert divergence([LogRecord("plant", "discard", "", BOUND_REFUSAL)], _rows()[:0], H) is None


def test_outcome_lines_tell_diverged_from_failed_runs():
    entries = [{"key": "a", "status": "ok"},
               {"key": "b", "status": "diverged", "divergence": Divergence(1.5, "it left").as_dict()},
               {"key": "c", "status": "failed", "error": "it broke"}]
    assert outcome_lines(entries) == (
        ["b: diverged at t = 1.5 s: it left"], ["c: it broke"])
