"""S-DMRAC and DMRAC through the controller FMU and the master, paper scenario, h = 0.01 s."""
from __future__ import annotations

import numpy as np
import pytest

from cosim.inprocess import run_inprocess
from cosim.master import SimulationError
from cosim.system import closed_loop
from fmu_common.scenarios import get_scenario
from fmu_controller.modes import DEEP_MODES
from tests.fmi_driver import Driven

pytestmark = pytest.mark.slow  # 100 s deep-mode co-simulations

PAPER = get_scenario("paper")
H = 0.01


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


@pytest.fixture(scope="module")
def runs(fmus):
    out = {}
    for name, params in {"baseline": {"mode": "baseline"}, "sdmrac": {"mode": "sdmrac"},
                         "dmrac": {"mode": "dmrac"},
                         "async": {"mode": "sdmrac", "trainer": "async"}}.items():
        out[name] = closed_loop(fmus, PAPER, params).run(PAPER.stop_time, H)
    return out


@pytest.mark.parametrize("mode", DEEP_MODES)
def test_deep_modes_track_at_least_3x_better_than_baseline(runs, mode):
    assert rms(runs[mode]["controller.e_phi"]) < rms(runs["baseline"]["controller.e_phi"]) / 3
    assert runs[mode]["controller.train_count"][-1] >= 15  # training happened, every 5 s
    assert runs[mode]["controller.train_rejected"][-1] == 0


@pytest.mark.parametrize("mode", DEEP_MODES)
def test_deep_estimate_follows_delta_over_the_last_50_s(runs, mode):
    d = runs[mode]
    late = d["time"] >= 50.0
    err = rms(d["controller.u_ad"][late] - d["plant.Delta"][late])
    assert err < 0.35 * rms(d["plant.Delta"][late])  # Delta is about 1 rad/s^2 here


def test_sdmrac_band_is_positive_and_dmrac_has_none(runs):
    d = runs["sdmrac"]
    adapting = d["controller.W_norm"] > 0  # W starts at 0 (and e starts at 0): no spread yet
    assert adapting.mean() > 0.99 and np.all(d["controller.u_ad_std"][adapting] > 0)
    assert np.all(runs["dmrac"]["controller.u_ad_std"] == 0)


def test_buffer_respects_its_budget(runs):
    assert 0 < runs["sdmrac"]["controller.buffer_size"].max() <= 200


def test_async_trainer_swaps_every_round_in_train_lag_later_with_comparable_tracking(runs):
    """Rounds fall due every 5 s, start when due or a little later (once the tracking error has
    settled and the previous round is in), and are swapped in train_lag = 5 s after they
    started, in simulated time, on any host: the k-th arrives within a second after 5 + 5 k s
    (the rounds due at 95 s and 100 s may arrive too late)."""
    a, s = runs["async"], runs["sdmrac"]
    count = a["controller.train_count"]
    arrived = a["time"][1:][np.diff(count) > 0]
    due_plus_lag = np.arange(10.0, 10.0 + 5.0 * arrived.size - 1e-9, 5.0)
    assert arrived.size >= 18 and np.all(arrived >= due_plus_lag - 1e-9)
    assert np.all(arrived < due_plus_lag + 1.0), arrived
    assert np.any(arrived > due_plus_lag + 1e-9)  # some rounds did wait
    assert count[-1] == arrived.size and a["controller.train_rejected"][-1] == 0
    assert rms(a["controller.e_phi"]) < 1.5 * rms(s["controller.e_phi"])


def test_async_fmu_equals_the_inprocess_core(runs):
    data, info = run_inprocess(PAPER, H, {"mode": "sdmrac", "trainer": "async"})
    for col in ("plant.phi", "controller.u_ad", "controller.u_ad_std", "controller.W_norm"):
        assert np.array_equal(runs["async"][col], data[col]), col
    assert info["train_count"] == runs["async"]["controller.train_count"][-1] >= 18


def test_same_seed_gives_bit_identical_cosimulations(fmus, runs):
    again = closed_loop(fmus, PAPER, {"mode": "sdmrac"}).run(PAPER.stop_time, H)
    assert np.array_equal(again.data, runs["sdmrac"].data)
    other = closed_loop(fmus, PAPER, {"mode": "sdmrac", "seed": 1}).run(20.0, H)
    assert not np.array_equal(other["controller.u_ad"], runs["sdmrac"]["controller.u_ad"][:2001])


def test_fmu_equals_the_inprocess_core(runs):
    data, _ = run_inprocess(PAPER, H, {"mode": "sdmrac"})
    for col in ("plant.phi", "controller.u_ad", "controller.u_ad_std", "controller.W_norm"):
        assert np.array_equal(runs["sdmrac"][col], data[col]), col


SMALL = {"mode": "sdmrac", "hidden_sizes": "16,16", "features": 6, "train_interval": 2.0}


def test_trained_network_saved_at_terminate_is_loaded_by_the_next_run(fmus, tmp_path):
    path = tmp_path / "net.pt"
    first = closed_loop(fmus, PAPER, {**SMALL, "save_weights_file": str(path)}).run(30.0, H)
    assert path.stat().st_size > 1000
    w_end = [first[f"controller.W_{i}"][-1] for i in range(1, 8)]
    second = closed_loop(fmus, PAPER, {**SMALL, "weights_file": str(path)}).run(1.0, H)
    w_start = [second[f"controller.W_{i}"][0] for i in range(1, 8)]
    assert w_start == w_end  # long-term learning: the run resumes with the saved features and W


@pytest.mark.parametrize("content,fragment", [(None, "no such file"), (b"garbage", "not a readable")])
def test_missing_or_bad_weights_file_is_an_fmi_error(fmus, tmp_path, content, fragment):
    path = tmp_path / "w.pt"
    if content is not None:
        path.write_bytes(content)
    ctrl = Driven(fmus["controller"], "c", {**SMALL, "weights_file": str(path)})
    errors = [m[2] for m in ctrl.messages if m[0] == "error"]
    assert errors and str(path) in errors[0] and fragment in errors[0].lower()
    assert ctrl.try_step(0.0, H) == "discard"
    ctrl.close()


def test_mismatched_weights_file_names_the_difference(fmus, tmp_path):
    path = tmp_path / "net.pt"
    closed_loop(fmus, PAPER, {**SMALL, "save_weights_file": str(path)}).run(1.0, H)
    with pytest.raises(SimulationError, match=r"controller failed at t = 0 s during initialize.*"
                                              r"net\.pt.*2-16-16-6"):
        closed_loop(fmus, PAPER, {**SMALL, "features": 8, "weights_file": str(path)}).run(1.0, H)


def test_weights_file_that_would_run_code_is_refused(fmus, tmp_path):
    """A pickle with a code-executing payload is rejected by the weights-only loader."""
    import pickle

    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    path = tmp_path / "evil.pt"
    import torch

    torch.save({"net": Payload()}, path)
    ctrl = Driven(fmus["controller"], "c", {**SMALL, "weights_file": str(path)})
    assert any(m[0] == "error" and str(path) in m[2] for m in ctrl.messages)
    assert not marker.exists()
    ctrl.close()
    assert pickle  # the payload above is a real pickle payload
