"""DeepLearner: features, file round trip, determinism, state, rejected rounds, async trainer."""
from __future__ import annotations

import math
import os
import sys
import time

import numpy as np
import pytest

import fmu_controller.training_schedule as training_schedule
import fmu_controller.training_worker as training_worker
from cosim.inprocess import run_inprocess
from fmu_common.scenarios import get_scenario
from fmu_common.state_codec import decode_state, encode_state
from fmu_controller.config import ConfigError, ControllerConfig
from fmu_controller.controller import build_controller
from fmu_controller.head_refit import refit_head
from fmu_controller.learner import DeepLearner
from fmu_controller.modes import DEEP_MODES
from fmu_controller.network import Architecture, FeatureNetwork
from fmu_controller.weights_file import WeightsFileError, load_network, save_network
from tests import torch_reference

PAPER = get_scenario("paper")
SMALL = {"hidden_sizes": "16,16", "features": 6, "train_steps": 20, "batch_size": 32,
         "targets": "mrgen"}  # the tests give the targets


def _learner(**params) -> DeepLearner:
    return DeepLearner(ControllerConfig.from_values({**SMALL, **params}))


def _feed(learner: DeepLearner, n: int, h: float = 0.01) -> np.ndarray:
    """Observe n steps of a smooth trajectory with targets 1 + phi p (a stand-in for MRGeN
    targets), keeping W as the controller would; return the last W."""
    W = np.full(learner.features.size, 0.1)
    s = np.linspace(0.0, 6.0, n)
    for i, (phi, p) in enumerate(zip(np.sin(s), 2.0 * np.cos(1.3 * s))):
        new = learner.observe((i + 1) * h, np.array([phi, p]), 1.0 + phi * p, W)
        W = W if new is None else new
        learner.features.resample()
    return W


# ------------------------------------------------------------------ features
@pytest.mark.parametrize("mode", DEEP_MODES)
@pytest.mark.parametrize("activation", ["tanh", "relu"])
@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_inference_copy_agrees_with_the_torch_reference_to_its_precision(mode, activation,
                                                                         precision):
    """1e-12 in float64; in float32 (the control step's default) a few float32 roundings."""
    config = ControllerConfig(mode=mode, activation=activation)
    net = FeatureNetwork(Architecture.from_config(config), 1.0, np.random.default_rng(1),
                         dtype=precision)
    fast = net.inference()
    params = torch_reference.parameters(net)
    rng = np.random.default_rng(2)
    n = 10 if mode == "sdmrac" else 1
    for phi, p in rng.uniform(-2.0, 2.0, (20, 2)):
        noises = [rng.standard_normal((n, w)) for w in net.noise_widths()]
        x = np.array([[phi, p]])
        ref = torch_reference.features(net, params, np.repeat(x, n, 0), noises).detach().numpy()
        got = fast(x, noises)
        assert got.dtype == np.dtype(precision)
        assert got.shape == (n, 10)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 if precision == "float64" else 3e-6)


def test_features_are_fixed_between_resamples_and_change_after():
    learner = _learner(mode="sdmrac", mc_samples=7)
    f = learner.features
    a = f.features(0.3, -0.4)
    assert a.shape == (7, 7) and f.size == 7 and f.draws == 7
    np.testing.assert_array_equal(a[:, -1], 1.0)
    np.testing.assert_array_equal(f.features(0.3, -0.4), a)
    assert np.ptp(a[:, 0]) > 0  # the draws differ from each other
    f.resample()
    assert not np.array_equal(f.features(0.3, -0.4), a)


@pytest.mark.parametrize("draws", [6, 7])
def test_feature_noise_comes_in_antithetic_pairs(draws):
    f = _learner(mode="sdmrac", mc_samples=draws).features
    half = draws // 2
    for eps in f.noises:
        np.testing.assert_array_equal(eps[half:2 * half], -eps[:half])
    if draws % 2:  # the odd draw out is its own
        assert all(not np.allclose(np.abs(e[-1]), np.abs(e[0])) for e in f.noises)


def test_antithetic_pairs_make_the_mean_estimate_less_noisy_than_independent_draws():
    """Across 400 resamples at one state, the spread of the 10-draw mean of W^T Phi_i with
    antithetic pairs is well below that of 10 independent draws (same network, same W)."""
    learner = _learner(mode="sdmrac", mc_samples=10, prior_sigma=1.0)
    f = learner.features
    W = np.random.default_rng(8).uniform(-1.0, 1.0, f.size)
    x = np.array([[0.7, -1.2]])
    rng = np.random.default_rng(9)
    paired, independent = [], []
    for _ in range(400):
        f.resample()
        paired.append(float(f.features(*x[0]).mean(axis=0) @ W))
        noises = [rng.standard_normal(e.shape) for e in f.noises]
        h = f.network(x, noises)
        independent.append(float(np.mean(h @ W[:-1]) + W[-1]))
    assert np.mean(paired) == pytest.approx(np.mean(independent), abs=4 * np.std(independent) / 20)
    assert np.std(paired) < 0.5 * np.std(independent)


def test_dmrac_features_are_one_deterministic_draw():
    learner = _learner(mode="dmrac", mc_samples=7)
    f = learner.features
    a = f.features(0.3, -0.4)
    f.resample()
    assert f.draws == 1 and a.shape == (1, 7)
    np.testing.assert_array_equal(f.features(0.3, -0.4), a)


# ------------------------------------------------------------------ files
@pytest.mark.parametrize("mode", DEEP_MODES)
def test_saved_network_loads_back_bit_identically(tmp_path, mode):
    path = str(tmp_path / "net.pt")
    a = _learner(mode=mode, train_interval=0.5, save_weights_file=path)
    last_w = _feed(a, 120)
    assert a.stats()["train_count"] >= 1
    a.close()
    b = _learner(mode=mode, weights_file=path)
    assert not np.array_equal(last_w, last_w.astype(np.float32))  # W is not a float32 number
    np.testing.assert_array_equal(b.initial_weights(np.zeros(7)), last_w)
    rng = np.random.default_rng(3)
    for phi, p in rng.uniform(-2, 2, (10, 2)):
        noises = [rng.standard_normal((4, w)) for w in a.net.noise_widths()]
        x = np.array([[phi, p]])
        np.testing.assert_array_equal(b.net.inference()(x, noises), a.net.inference()(x, noises))
    sa, sb = a.net.state_arrays(), b.net.state_arrays()
    layers = [k for k in sa if not k.startswith("head.")]  # the head's place online is W
    assert sa.keys() == sb.keys() and all(np.array_equal(sa[k], sb[k]) for k in layers)


def test_mismatched_architecture_names_the_file_and_the_difference(tmp_path):
    path = str(tmp_path / "dmrac.pt")
    config = ControllerConfig(mode="dmrac", hidden_sizes="16,16", features=6)
    save_network(path, FeatureNetwork(Architecture.from_config(config), 1.0,
                                      np.random.default_rng(0)))
    for other in ({"mode": "sdmrac"}, {"hidden_sizes": "16,32"}, {"activation": "relu"}):
        wanted = ControllerConfig(**{**config.as_dict(), **other})
        with pytest.raises(WeightsFileError) as err:
            load_network(path, Architecture.from_config(wanted), 1.0)
        message = str(err.value)
        assert path in message and "16-16-6" in message and "needs" in message
    with pytest.raises(ConfigError, match="16-32-6"):  # through the learner, as the FMU sees it
        _learner(mode="dmrac", hidden_sizes="16,32", weights_file=path)


def test_missing_or_garbage_weights_file_is_a_clear_error(tmp_path):
    missing = str(tmp_path / "nope.pt")
    with pytest.raises(WeightsFileError, match="no such file") as err:
        _learner(mode="sdmrac", weights_file=missing)
    assert missing in str(err.value)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a torch file")
    with pytest.raises(WeightsFileError, match="not a readable network file"):
        _learner(mode="sdmrac", weights_file=str(garbage))
    assert issubclass(WeightsFileError, ValueError)


def test_save_into_a_missing_folder_is_refused_at_initialisation(tmp_path):
    path = str(tmp_path / "no" / "dir" / "x.pt")
    with pytest.raises(WeightsFileError, match="save_weights_file .* does not exist"):
        _learner(mode="dmrac", save_weights_file=path)


def test_failed_save_at_close_is_an_error_message_not_an_exception(tmp_path):
    folder = tmp_path / "out"
    folder.mkdir()
    learner = _learner(mode="dmrac", save_weights_file=str(folder / "x.pt"))
    folder.rmdir()  # gone by the end of the run
    learner.close()
    messages = [(level, text) for level, text in learner.drain_messages() if "could not save" in text]
    assert [level for level, _ in messages] == ["error"]
    assert messages[0][1].startswith("save_weights_file: ")


@pytest.mark.parametrize("parameter", ["weights_file", "save_weights_file"])
def test_without_torch_a_weights_file_is_refused_at_initialisation_naming_it(
        tmp_path, monkeypatch, parameter):
    path = tmp_path / "net.pt"
    save_network(str(path), _learner(mode="sdmrac").net)  # an existing, valid file
    monkeypatch.setitem(sys.modules, "torch", None)  # import torch now raises ImportError
    with pytest.raises(WeightsFileError) as err:
        _learner(mode="sdmrac", **{parameter: str(path)})
    assert str(err.value).startswith(f"{parameter} = {str(path)!r}: ")
    assert "install torch" in str(err.value)


# ------------------------------------------------------------------ determinism and state
@pytest.mark.parametrize("mode", DEEP_MODES)
def test_same_seed_gives_bit_identical_sync_runs(mode):
    params = {"mode": mode, "seed": 3}
    a, info_a = run_inprocess(PAPER, 0.01, params, stop_time=15.0)
    b, info_b = run_inprocess(PAPER, 0.01, params, stop_time=15.0)
    c, _ = run_inprocess(PAPER, 0.01, {**params, "seed": 4}, stop_time=5.0)
    assert info_a["train_count"] == 3 and info_b["train_count"] == 3  # at t = 5, 10, 15 s
    assert a.tobytes() == b.tobytes()
    assert not np.array_equal(a["controller.u_ad"][:500], c["controller.u_ad"][:500])


def _closed_loop(core, k0: int, k1: int, phi: float, p: float, h: float = 0.01):
    """Step controller and plant from step k0 to k1; return recorded outputs and the end state."""
    from fmu_plant import wing_rock
    rows = []
    for k in range(k0, k1):
        r = PAPER.command(k * h)
        ev = core.evaluate(phi, p, r)
        rows.append((ev.delta_a, ev.u_ad, ev.u_ad_std, *core.W))
        core.advance(phi, p, r, h)
        phi, p = wing_rock.integrate(wing_rock.PAPER_WEIGHTS, phi, p, ev.delta_a, h, 5e-3)
    return np.array(rows), phi, p


@pytest.mark.parametrize("mode", DEEP_MODES)
def test_set_state_of_get_state_reproduces_the_future_exactly(mode):
    """Through the FMU state codec (plain data only), with training rounds in the future window,
    some of which wait for the tracking error of the step's transient to settle."""
    config = ControllerConfig.from_values({**SMALL, "mode": mode, "train_interval": 1.0})
    a = build_controller(config)
    _, phi, p = _closed_loop(a, 0, 2150, *PAPER.x0)  # into the +1 rad step
    blob = encode_state(a.get_state())
    rounds_before = a.learner.stats()["train_count"]
    a.drain_messages()
    future_a, _, _ = _closed_loop(a, 2150, 2600, phi, p)
    b = build_controller(config)
    b.set_state(decode_state(blob))
    future_b, _, _ = _closed_loop(b, 2150, 2600, phi, p)
    assert rounds_before >= 10 and a.learner.stats()["train_count"] >= rounds_before + 3
    assert any("after the tracking error settled" in text for _, text in a.drain_messages())
    assert a.learner.stats() == b.learner.stats()
    assert future_a.tobytes() == future_b.tobytes()


def test_async_state_holds_a_finished_round_that_both_copies_swap_in_identically():
    a = _learner(mode="sdmrac", trainer="async", train_interval=0.5, train_lag=0.06)
    _feed(a, 55)  # crosses t = 0.5 s: a round starts in the background, due at 0.56 s
    state = a.get_state()  # waits for it
    assert state["trainer"]["pending"] is not None
    b = _learner(mode="sdmrac", trainer="async", train_interval=0.5, train_lag=0.06)
    b.set_state(decode_state(encode_state(state)))
    x, W = np.array([0.1, 0.2]), np.zeros(7)
    wa = a.observe(0.56, x, 1.0, W)
    wb = b.observe(0.56, x, 1.0, W)
    assert wa is not None and np.array_equal(wa, wb)
    np.testing.assert_array_equal(a.features.features(0.1, 0.2), b.features.features(0.1, 0.2))
    a.close()
    b.close()


# ------------------------------------------------------------------ rounds
def test_round_keeps_u_ad_close_to_the_previous_estimate_on_the_buffer():
    """Targets W^T Phi_old(x_i) with the current W: after the round (trained features, refitted
    W), W_new^T Phi_new(x_i) reproduces them to a small fraction of their spread."""
    learner = _learner(mode="dmrac", train_interval=1.0, learning_rate=1e-3, train_steps=50)
    W = np.linspace(-1.0, 1.0, 7)
    rng = np.random.default_rng(5)
    xs = rng.uniform(-1.5, 1.5, (300, 2))
    targets = np.array([float(learner.features.features(*x)[0] @ W) for x in xs])
    for x, y in zip(xs, targets):
        assert learner.observe(0.5, x, y, W) is None
    new_w = learner.observe(1.0, xs[0], targets[0], W)  # the round due at t = 1 s
    assert new_w is not None and learner.stats()["train_count"] == 1
    after = np.array([float(learner.features.features(*x)[0] @ new_w) for x in learner.buffer.data_x])
    before = learner.buffer.y
    assert np.sqrt(np.mean((after - before) ** 2)) < 0.05 * np.std(before)


def test_new_w_is_scaled_into_the_projection_ball():
    learner = _learner(mode="dmrac", train_interval=0.5, W_max=0.05)
    W = np.full(7, 0.5)
    swapped = []
    s = np.linspace(0, 3, 80)
    for i, (phi, p) in enumerate(zip(np.sin(s), np.cos(s))):
        new = learner.observe((i + 1) * 0.01, np.array([phi, p]), 3.0, W)
        if new is not None:
            swapped.append(new)
    assert swapped and all(np.linalg.norm(w) <= 0.05 * (1 + 1e-12) for w in swapped)


def _observe_errors(learner: DeepLearner, errors, h: float = 0.01) -> list[float]:
    """Observe one step per entry of ``errors`` (the tracking error |e| at its start) at a fixed
    state; return the times at which a round was swapped in."""
    W, swaps = np.full(learner.features.size, 0.1), []
    for i, error in enumerate(errors):
        t = round((i + 1) * h, 10)
        if learner.observe(t, np.array([0.1 * i % 1.0, 0.3]), 1.0, W, h=h,
                           tracking_error=error) is not None:
            swaps.append(t)
    return swaps


def test_a_due_round_waits_while_the_tracking_error_rises_above_its_recent_rms():
    """Rounds due at t = 1 s: |e| = 0.01 before, 0.05 from t = 0.9 s to 1.2 s (a transient),
    0.01 after.  The round waits until |e| is back at or below its RMS over the last interval,
    which the 0.05 stretch has raised: the step ending at 1.21 s, whose error (0.01) is the
    first below it."""
    learner = _learner(mode="dmrac", train_interval=1.0)
    errors = [0.05 if 0.9 <= i * 0.01 < 1.2 - 1e-9 else 0.01 for i in range(150)]
    assert _observe_errors(learner, errors) == [1.21]
    info = [text for level, text in learner.drain_messages() if level == "info"]
    assert any("due at t = 1 s starts at t = 1.21 s, after the tracking error settled" in m
               for m in info), info


def test_a_round_waits_at_most_one_train_interval_and_the_schedule_keeps_its_grid():
    """An error that grows all the time: the round due at t = 1 s starts at t = 2 s; the next
    falls due at t = 3 s and starts there once the error falls (ratio 1)."""
    learner = _learner(mode="dmrac", train_interval=1.0)
    errors = [math.exp(i * 0.01) for i in range(300)] + [0.1] * 20
    assert _observe_errors(learner, errors) == [2.0, 3.01]
    info = [text for level, text in learner.drain_messages() if level == "info"]
    assert any("due at t = 1 s starts at t = 2 s, after one train_interval" in m for m in info)


def test_with_swap_error_ratio_0_rounds_start_when_due_whatever_the_error():
    learner = _learner(mode="dmrac", train_interval=1.0, swap_error_ratio=0.0)
    errors = [math.exp(i * 0.01) for i in range(210)]
    assert _observe_errors(learner, errors) == [1.0, 2.0]


def test_the_settling_test_uses_the_weighted_mean_of_the_earlier_errors():
    """:meth:`DeepLearner._settled` against the weighted mean computed directly: weights
    ``a_i prod_(j > i) (1 - a_j)``, ``a_i = 1 - exp(-h_i / T)``, normalised, over steps of
    random lengths."""
    learner = _learner(mode="dmrac", train_interval=0.7, swap_error_ratio=1.3)
    rng = np.random.default_rng(3)
    hs, errors = rng.uniform(0.001, 0.2, 60), rng.uniform(0.0, 1.0, 60)
    for k in range(60):
        if k:
            a = 1.0 - np.exp(-hs[:k] / 0.7)
            weights = a * np.array([np.prod(1.0 - a[i + 1:k]) for i in range(k)])
            mean = float(weights @ errors[:k] ** 2 / weights.sum())
            expected = errors[k] ** 2 <= 1.3 ** 2 * mean
        else:
            expected = True  # no earlier step
        assert learner._settled(float(errors[k]), float(hs[k])) == expected


def test_round_with_a_nan_target_is_rejected_counted_and_control_continues():
    config = ControllerConfig.from_values({**SMALL, "mode": "sdmrac", "train_interval": 1.0,
                                           "swap_error_ratio": 0.0})  # rounds start when due
    core = build_controller(config)
    _, phi, p = _closed_loop(core, 0, 150, *PAPER.x0)  # one accepted round at t = 1 s
    assert core.learner_stats()["train_count"] == 1
    core.drain_messages()
    core.learner.buffer.y[0] = np.nan  # corrupt the stored data (a target that overflowed)
    net_before = core.learner.net
    rows, phi, p = _closed_loop(core, 150, 450, phi, p)  # rounds due at t = 2, 3, 4 s
    stats = core.learner_stats()
    assert stats["train_rejected"] == 3 and stats["train_count"] == 1
    assert core.learner.net is net_before  # the previous features stay
    warnings = [text for level, text in core.drain_messages() if level == "warning"]
    assert len(warnings) == 3 and all("non-finite loss" in w for w in warnings)
    assert np.isfinite(rows).all() and abs(phi) < 0.5


def test_non_finite_data_point_is_not_stored_and_reported_once():
    learner = _learner(mode="dmrac")
    for t in (0.01, 0.02):
        learner.observe(t, np.array([np.nan, 0.0]), 1.0, np.zeros(7))
    learner.observe(0.03, np.array([0.0, 0.0]), np.inf, np.zeros(7))
    assert learner.buffer.size == 0
    assert [level for level, _ in learner.drain_messages()] == ["warning"]


def test_async_trainer_completes_a_round_and_swaps_it_in_at_a_later_step():
    learner = _learner(mode="sdmrac", trainer="async", train_interval=0.5, train_lag=0.06)
    _feed(learner, 55)  # the round starts at t = 0.5 s in the background
    assert learner.stats()["train_count"] == 0
    assert learner.trainer.wait(30.0)
    new_w = learner.observe(0.56, np.array([0.0, 0.0]), 1.0, np.zeros(7))
    assert new_w is not None and learner.stats()["train_count"] == 1
    info = [text for level, text in learner.drain_messages() if level == "info"]
    assert any("at t = 0.5 s (applied at t = 0.56 s)" in text for text in info)
    started = time.perf_counter()
    learner.close()
    assert time.perf_counter() - started < 1.0


def test_close_stops_a_long_async_round_promptly():
    learner = _learner(mode="sdmrac", trainer="async", train_interval=0.5, train_lag=0.06,
                       train_steps=100_000)
    _feed(learner, 55)
    assert learner.trainer.busy
    started = time.perf_counter()
    learner.close()
    assert time.perf_counter() - started < 1.0
    assert not learner.trainer.busy


@pytest.fixture
def thread_trainer(monkeypatch):
    """Async rounds on the background thread, as in a host without a Python executable."""
    monkeypatch.setattr(training_worker, "python_executable", lambda: None)


def test_an_async_round_that_started_late_delays_the_next_instead_of_skipping_it(thread_trainer):
    """train_lag = train_interval = 1 s.  The round due at 1 s waits for the error to settle and
    starts at 1.21 s, so it is swapped in at 2.21 s, after the next fell due at 2 s: that one
    waits for the swap-in and starts there (before, it was skipped as falling due while a round
    was in flight), and so on."""
    learner = _learner(mode="dmrac", trainer="async", train_interval=1.0, train_lag=1.0)
    errors = [0.05 if 0.9 <= i * 0.01 < 1.2 - 1e-9 else (0.01 if i < 90 else 0.001)
              for i in range(450)]
    try:
        assert _observe_errors(learner, errors) == [2.21, 3.21, 4.21]
        texts = [text for _, text in learner.drain_messages()]
        assert not any("skipped" in text for text in texts)
        assert any("due at t = 2 s starts at t = 2.21 s" in text for text in texts)
    finally:
        learner.close()


def test_async_round_shortens_the_switch_interval_only_while_it_runs(thread_trainer):
    """The training thread and the stepping thread share the GIL; see _FastThreadSwitching."""
    before = sys.getswitchinterval()
    learner = _learner(mode="sdmrac", trainer="async", train_interval=0.5, train_lag=0.06,
                       train_steps=100_000)
    assert "background thread" in learner.drain_messages()[0][1]
    _feed(learner, 55)
    assert learner.trainer.busy
    assert sys.getswitchinterval() == pytest.approx(training_schedule.ASYNC_SWITCH_INTERVAL)
    learner.close()
    assert sys.getswitchinterval() == pytest.approx(before)


def test_exception_in_the_async_thread_is_a_rejected_round(monkeypatch, thread_trainer):
    def boom(*args, **kwargs):
        raise RuntimeError("simulated failure")

    monkeypatch.setattr(training_schedule, "train_round", boom)
    learner = _learner(mode="dmrac", trainer="async", train_interval=0.5, train_lag=0.06)
    _feed(learner, 55)
    assert learner.trainer.wait(10.0)
    assert learner.observe(0.6, np.array([0.0, 0.0]), 1.0, np.zeros(7)) is None
    stats = learner.stats()
    assert stats["train_rejected"] == 1 and stats["train_count"] == 0
    warnings = [text for level, text in learner.drain_messages() if level == "warning"]
    assert len(warnings) == 1 and "RuntimeError: simulated failure" in warnings[0]
    learner.close()


# ------------------------------------------------------------------ async: deterministic swap-in
ASYNC = {**SMALL, "mode": "sdmrac", "trainer": "async", "train_interval": 1.0, "train_lag": 0.5,
         "swap_error_ratio": 0.0}  # rounds start when due


class HeldRounds:
    """Reference for the async trainer: each round computed at once by the sync trainer, at
    the step that starts it, and held until the learner collects it (at t + train_lag)."""

    asynchronous = True

    def __init__(self, config: ControllerConfig) -> None:
        self._sync = training_schedule.Trainer(ControllerConfig.from_values(
            {**config.as_dict(), "trainer": "sync"}))
        self._held = None

    def start(self, *args):
        assert self._held is None
        self._held = self._sync.start(*args)

    def collect(self):
        held, self._held = self._held, None
        return held

    def wait(self, timeout: float) -> bool:
        return True

    def close(self, timeout: float) -> bool:
        return True


def _async_run(reference: bool = False, until: int = 450):
    """ASYNC in a closed loop from t = 0 for ``until`` steps of 0.01 s: the recorded outputs and
    the times at which train_count grew."""
    core = build_controller(ControllerConfig.from_values(ASYNC))
    if reference:
        core.learner.trainer.close(1.0)
        core.learner.trainer = HeldRounds(core.config)
    rows, swaps, counts = [], [], 0
    phi, p = PAPER.x0
    for k in range(until):
        chunk, phi, p = _closed_loop(core, k, k + 1, phi, p)
        rows.append(chunk)
        if core.learner_stats()["train_count"] > counts:
            counts = core.learner_stats()["train_count"]
            swaps.append(round(core.time, 9))
    core.close()
    return np.vstack(rows), swaps


@pytest.fixture(scope="module")
def async_reference():
    return _async_run(reference=True)


def test_async_reference_swaps_each_round_in_at_exactly_t_plus_lag(async_reference):
    rows, swaps = async_reference
    assert swaps == [1.5, 2.5, 3.5, 4.5]  # rounds started at 1, 2, 3, 4 s, train_lag = 0.5 s
    sync = build_controller(ControllerConfig.from_values({**ASYNC, "trainer": "sync"}))
    sync_rows, _, _ = _closed_loop(sync, 0, 450, *PAPER.x0)
    assert np.array_equal(sync_rows[:100], rows[:100])  # identical before the first round
    assert not np.array_equal(sync_rows[100:160], rows[100:160])  # sync swaps in at t = 1 s


def test_async_equals_the_reference_bit_for_bit_however_slow_the_worker(
        async_reference, monkeypatch):
    rows, swaps = async_reference
    fast, fast_swaps = _async_run()
    original = training_worker.WorkerProcess.train

    def slow_train(self, request):
        time.sleep(0.4)  # 40 steps' worth of simulated time at this loop's speed, or more
        return original(self, request)

    monkeypatch.setattr(training_worker.WorkerProcess, "train", slow_train)
    slow, slow_swaps = _async_run()
    assert fast_swaps == slow_swaps == swaps
    assert fast.tobytes() == rows.tobytes()
    assert slow.tobytes() == rows.tobytes()


def test_async_on_the_thread_fallback_equals_the_reference(async_reference, thread_trainer):
    rows, swaps = async_reference
    threaded, threaded_swaps = _async_run()
    assert threaded_swaps == swaps and threaded.tobytes() == rows.tobytes()


def test_the_adaptation_made_during_the_lag_is_kept_by_the_refit_at_the_swap():
    learner = _learner(mode="dmrac", trainer="async", train_interval=0.5, train_lag=0.06)
    w_start = _feed(learner, 50)  # the round starts at t = 0.5 s from this W
    w_later = w_start + 0.01 * np.arange(7)  # what the MRAC law did while it ran
    x = np.array([0.1, 0.2])
    for t in (0.51, 0.52, 0.53, 0.54, 0.55):
        assert learner.observe(t, x, 1.0, w_later) is None
    old = learner.features.network
    before = float(learner.features.features(*x)[0] @ w_later)
    new_w = learner.observe(0.56, x, 1.0, w_later)
    assert new_w is not None and learner.features.network is not old
    assert abs(float(learner.features.features(*x)[0] @ new_w) - before) < 1e-12
    np.testing.assert_array_equal(new_w, refit_head(old, learner.features.network, [],
                                                    learner.buffer.data_x, learner.buffer.y, x,
                                                    w_later))
    learner.close()


def test_a_lag_above_the_interval_skips_the_rounds_due_meanwhile_and_warns():
    learner = _learner(mode="sdmrac", trainer="async", train_interval=0.2, train_lag=0.45)
    warnings = [text for level, text in learner.drain_messages() if level == "warning"]
    assert len(warnings) == 1 and "train_lag = 0.45 s exceeds train_interval = 0.2 s" in warnings[0]
    _feed(learner, 130)  # rounds due at 0.2, 0.4, ..., 1.2 s
    info = [text for level, text in learner.drain_messages() if level == "info"]
    # Started at 0.2 s (in at 0.65 s) and 0.8 s (in at 1.25 s).  The rounds due at 0.4 and
    # 1.0 s wait one interval for the swap-in and are then skipped, with those of 0.6 and 1.2 s.
    assert sum("skipped" in text for text in info) == 2
    applied = [text for text in info if "applied at" in text]
    assert len(applied) == 2 and "at t = 0.2 s (applied at t = 0.65 s)" in applied[0]
    assert "at t = 0.8 s (applied at t = 1.25 s)" in applied[1]
    learner.close()


# ------------------------------------------------------------------ worker process
def _round_inputs(mode: str):
    learner = _learner(mode=mode)
    rng = np.random.default_rng(11)
    x = rng.uniform(-1.0, 1.0, (25, 2))
    return learner, x, np.sin(x[:, 0]) + x[:, 1]


@pytest.mark.parametrize("mode", DEEP_MODES)
def test_a_round_in_the_worker_process_equals_the_same_round_in_process(mode):
    learner, x, y = _round_inputs(mode)
    config = learner.config
    local_net, local_opt = learner.net.copy(), learner.optimizer.copy()
    loss = training_schedule.train_round(local_net, local_opt, x, y, config,
                                      training_schedule.training_rng(config.seed, 4))
    worker = training_worker.WorkerProcess(training_worker.python_executable())
    try:
        reply = worker.train(training_worker.Request(config.as_dict(), 4, learner.net.theta,
                                                  learner.optimizer.state_arrays(), x, y))
    finally:
        worker.stop()
    assert reply.error is None and reply.loss == loss
    assert reply.theta.dtype == local_net.theta.dtype == np.float32
    np.testing.assert_array_equal(reply.theta, local_net.theta)
    np.testing.assert_array_equal(reply.optimizer["exp_avg_sq"], local_opt.state_arrays()["exp_avg_sq"])


def test_async_learner_trains_in_a_worker_process_and_says_so():
    learner = _learner(mode="sdmrac", trainer="async", train_interval=0.5, train_lag=0.06)
    assert learner.trainer.worker_executable is not None
    assert "worker process" in learner.drain_messages()[0][1]
    _feed(learner, 55)
    assert learner.trainer.wait(30.0)
    assert learner.observe(0.56, np.array([0.0, 0.0]), 1.0, np.zeros(7)) is not None
    assert learner.stats()["train_count"] == 1
    learner.close()


def test_an_error_in_the_worker_is_a_rejected_round_naming_it():
    learner, x, y = _round_inputs("dmrac")
    worker = training_worker.WorkerProcess(training_worker.python_executable())
    try:
        reply = worker.train(training_worker.Request({"mode": "fancy"}, 1, learner.net.theta,
                                                  learner.optimizer.state_arrays(), x, y))
        assert reply.theta is None and "ConfigError" in reply.error and "fancy" in reply.error
        # the worker goes on serving
        good = worker.train(training_worker.Request(learner.config.as_dict(), 1, learner.net.theta,
                                                 learner.optimizer.state_arrays(), x, y))
        assert good.error is None and np.isfinite(good.loss)
    finally:
        worker.stop()


def test_a_killed_workers_round_is_computed_at_the_swap_and_the_next_round_gets_a_new_one():
    """The round is the same numbers wherever it runs, so a worker that dies costs time only."""
    settings = dict(mode="sdmrac", train_interval=0.5, train_lag=0.06, train_steps=3000)
    learner = _learner(trainer="async", **settings)
    _feed(learner, 55)  # a long round is running in the worker
    assert learner.trainer.busy
    learner.trainer._worker._process.kill()
    assert learner.trainer.wait(10.0)
    assert learner.observe(0.56, np.array([0.0, 0.0]), 1.0, np.zeros(7)) is not None
    assert learner.stats()["train_count"] == 1 and learner.stats()["train_rejected"] == 0
    reference = _learner(trainer="sync", **settings)
    _feed(reference, 55)  # the same round, at t = 0.5 s
    assert reference.stats()["train_count"] == 1
    np.testing.assert_array_equal(learner.net.theta, reference.net.theta)
    assert learner.trainer.rounds_here == 1
    assert learner.observe(1.0, np.array([0.0, 0.0]), 1.0, np.zeros(7)) is None  # round 2 starts
    assert learner.trainer.wait(30.0) and learner.trainer._worker is not None  # a new worker
    assert learner.observe(1.06, np.array([0.0, 0.0]), 1.0, np.zeros(7)) is not None
    assert learner.stats()["train_count"] == 2 and learner.trainer.rounds_here == 1
    learner.close()
    reference.close()


def test_a_late_worker_is_overtaken_by_the_step_with_the_same_numbers(monkeypatch):
    """At the swap-in the step computes the round itself rather than waiting for a slow worker."""
    settings = dict(mode="sdmrac", train_interval=0.5, train_lag=0.06)
    original = training_worker.WorkerProcess.train

    def stuck_train(self, request):
        time.sleep(3.0)
        return original(self, request)

    monkeypatch.setattr(training_worker.WorkerProcess, "train", stuck_train)
    learner = _learner(trainer="async", **settings)
    _feed(learner, 55)
    started = time.perf_counter()
    assert learner.observe(0.56, np.array([0.0, 0.0]), 1.0, np.zeros(7)) is not None
    assert time.perf_counter() - started < 2.5  # did not wait for the worker's 3 s
    assert learner.trainer.rounds_here == 1
    reference = _learner(trainer="sync", **settings)
    _feed(reference, 55)
    np.testing.assert_array_equal(learner.net.theta, reference.net.theta)
    learner.close()
    reference.close()


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="SCHED_IDLE is Linux-only")
def test_the_worker_runs_on_spare_cpu_time_only():
    worker = training_worker.WorkerProcess(training_worker.python_executable())
    try:
        deadline = time.monotonic() + 30.0
        while (os.sched_getscheduler(worker._process.pid) != os.SCHED_IDLE
               and time.monotonic() < deadline):
            time.sleep(0.01)  # set by the worker itself, first thing
        assert os.sched_getscheduler(worker._process.pid) == os.SCHED_IDLE
    finally:
        worker.stop()


def test_dropping_an_async_learner_ends_its_worker_process():
    import gc
    learner = _learner(mode="dmrac", trainer="async")
    process = learner.trainer._worker._process
    assert process.poll() is None
    del learner
    gc.collect()
    assert process.wait(5.0) is not None


def test_a_worker_that_cannot_start_falls_back_to_the_thread_without_losing_the_round(
        tmp_path, monkeypatch):
    """E.g. an interpreter without numpy: the worker dies before its first reply."""
    fake = tmp_path / "python3-broken"
    fake.write_text("#!/bin/sh\necho 'ModuleNotFoundError: No module named numpy' >&2\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setattr(training_worker, "python_executable", lambda: str(fake))
    learner = _learner(mode="sdmrac", trainer="async", train_interval=0.5, train_lag=0.06)
    assert "worker process" in learner.drain_messages()[0][1]
    _feed(learner, 55)  # the round due at t = 0.5 s
    assert learner.trainer.wait(30.0)
    assert learner.observe(0.56, np.array([0.0, 0.0]), 1.0, np.zeros(7)) is not None
    stats = learner.stats()
    assert stats["train_count"] == 1 and stats["train_rejected"] == 0
    warnings = [text for level, text in learner.drain_messages() if level == "warning"]
    assert len(warnings) == 1 and "No module named numpy" in warnings[0]
    assert "exit code 1" in warnings[0] and "background thread" in warnings[0]
    assert learner.trainer.worker_executable is None
    assert "background thread" in learner.trainer.describe()
    learner.close()
