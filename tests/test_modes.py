"""The mode table tells the truth about the code, and every list of modes comes from it."""
from __future__ import annotations

import numpy as np
import pytest

from cosim.experiments.compare import CONTENDERS
from cosim.experiments.paper import MODE_LABELS, PAPER_MODES
from cosim.inprocess import run_inprocess
from fmu_common.scenarios import get_scenario
from fmu_controller.config import SETTINGS, ControllerConfig
from fmu_controller.controller import build_controller
from fmu_controller.modes import (BASES, DEEP_MODES, DETERMINISTIC_MODES, MODE_TABLE, MODES,
                                  mode_info, mode_label)

_SPEC = {v.name: v for v in SETTINGS}


def test_the_fmu_parameters_offer_exactly_the_modes_and_bases_of_the_tables():
    assert _SPEC["mode"].choices == MODES
    assert _SPEC["basis"].choices == BASES
    for mode in MODE_TABLE:
        assert f"{mode.name} ({mode.summary})" in _SPEC["mode"].description


@pytest.mark.parametrize("mode", MODE_TABLE, ids=lambda m: m.name)
def test_each_row_describes_the_controller_that_mode_builds(mode):
    core = build_controller(ControllerConfig(mode=mode.name, mc_samples=4))
    try:
        assert (core.learner is not None) == mode.deep
        assert (core.W.size > 0) == mode.adaptive
        draws = core.basis.draws if core.basis is not None else 0
        assert (draws > 1) == mode.bayesian
    finally:
        core.close(save=False)


@pytest.mark.parametrize("mode", MODE_TABLE, ids=lambda m: m.name)
def test_a_mode_is_random_exactly_when_the_seed_changes_its_run(mode):
    scenario = get_scenario("paper")
    runs = [run_inprocess(scenario, 0.01, {"mode": mode.name, "seed": seed, "mc_samples": 4,
                                           "hidden_sizes": "8", "features": 3},
                          stop_time=1.0)[0]["controller.u_ad"] for seed in (0, 1)]
    assert (not np.array_equal(*runs)) == mode.random


def test_the_experiments_derive_their_lists_from_the_table():
    assert set(PAPER_MODES) == set(MODES)
    assert DEEP_MODES == tuple(m.name for m in MODE_TABLE if m.deep)
    assert DETERMINISTIC_MODES == tuple(m.name for m in MODE_TABLE if not m.random)
    # every mode is a contender, and a mode with a fixed basis is one per basis
    per_mode = {m.name: sum(c.mode == m.name for c in CONTENDERS.values()) for m in MODE_TABLE}
    assert per_mode == {m.name: len(BASES) if m.uses_basis else 1 for m in MODE_TABLE}
    assert {c.label for c in CONTENDERS.values()} >= set(MODE_LABELS.values())
    assert mode_label("mrac", "rbf") == "MRAC (RBF basis)"


def test_an_unknown_mode_names_the_known_ones():
    with pytest.raises(KeyError, match="known: baseline, mrac, dmrac, sdmrac"):
        mode_info("fancy")
