"""The compiled kernels against their numpy reference, their build and where an FMU finds them."""
from __future__ import annotations

import math
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from cosim import kernel_build as fmu_kernel
from cosim.inprocess import run_inprocess
from fmu_common.scenarios import get_scenario
from fmu_controller import kernel, kernel_build
from fmu_controller.config import ControllerConfig
from fmu_controller.controller import build_controller
from fmu_controller.network import Architecture, FeatureNetwork

pytestmark = pytest.mark.skipif(kernel.library() is None, reason="no C kernel on this machine")


def _controller(monkeypatch, reference: bool, **values):
    if reference:
        monkeypatch.setenv(kernel.ENVIRONMENT, "numpy")
    else:
        monkeypatch.delenv(kernel.ENVIRONMENT, raising=False)
    return build_controller(ControllerConfig(**values))


@pytest.mark.parametrize("mode, hidden, draws, activation", [
    ("sdmrac", "100,200", 10, "tanh"), ("sdmrac", "100,200", 7, "tanh"),
    ("sdmrac", "5,17,3", 1, "relu"), ("dmrac", "100,200", 10, "tanh"), ("dmrac", "9", 1, "relu")])
def test_features_match_the_numpy_reference(mode, hidden, draws, activation):
    """Random networks (means and variances far from 0) at states across the flight envelope."""
    arch = Architecture(mode, tuple(int(w) for w in hidden.split(",")), 10, activation)
    net = FeatureNetwork(arch, 1.0, np.random.default_rng(3), dtype=np.float32)
    if arch.bayesian:
        net.rho[...] = np.random.default_rng(4).uniform(-4.0, 0.0, net.rho.size)
    frozen = net.inference()
    assert frozen.kernel is not None
    rng = np.random.default_rng(5)
    noises = ([rng.standard_normal((draws, w), dtype=np.float32) for w in net.noise_widths()])
    for phi, p in rng.uniform(-2.0, 2.0, (20, 2)):
        x = np.array([[phi, p]])
        got, want = frozen.basis_draws(x, noises), frozen.reference_basis_draws(x, noises)
        assert got.shape == want.shape == (draws if arch.bayesian else 1, 11)
        np.testing.assert_array_equal(got[:, -1], 1.0)
        assert np.max(np.abs(got - want)) < 1e-6


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_non_finite_states_give_non_finite_features_as_in_numpy(activation):
    """A NaN or infinite state reaches the features as numpy's would (the swap at such a state
    is refused on that), and large finite pre-activations saturate."""
    arch = Architecture("sdmrac", (8, 16), 4, activation)
    frozen = FeatureNetwork(arch, 1.0, np.random.default_rng(3), dtype=np.float32).inference()
    noises = [np.ones((4, w), np.float32) for w in (8, 16, 4)]
    for x in ([[np.nan, 0.0]], [[np.inf, 0.0]], [[1e30, -1e30]]):
        got = frozen.basis_draws(np.array(x), noises)
        with np.errstate(all="ignore"):  # numpy warns of what it computes here on purpose
            want = frozen.reference_basis_draws(np.array(x), noises)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
        finite = np.isfinite(want)
        assert np.max(np.abs(got[finite] - want[finite]), initial=0.0) < 1e-6


@pytest.mark.parametrize("draws, tau", [(10, 0.0), (10, 0.05), (7, 0.05), (1, 0.05)])
def test_noise_step_matches_the_numpy_reference(monkeypatch, draws, tau):
    """The same seed gives the same noise on both paths, step after step, to the float32
    spacing of the normals (fmu_controller/normals.py: C and numpy agree but for a rare last
    bit) carried through the Ornstein-Uhlenbeck steps."""
    series = []
    for reference in (False, True):
        f = _controller(monkeypatch, reference, mode="sdmrac", mc_samples=draws,
                        draw_correlation_time=tau).learner.features
        assert (f._noise_step is None) == reference
        steps = [f._noise.copy()]
        for _ in range(20):
            f.resample(0.01)
            steps.append(f._noise.copy())
        series.append(np.array(steps))
    assert np.all(np.abs(series[0] - series[1]) <= 4 * np.spacing(np.abs(series[1])))
    assert np.mean(series[0] == series[1]) >= 0.999


@pytest.mark.parametrize("draws, tau", [(10, 0.0), (10, 0.05), (7, 0.05), (1, 0.05)])
def test_noise_transform_equals_numpy_bit_for_bit(monkeypatch, draws, tau):
    """From the same normals (the fresh rows the kernel drew) the kernel's antithetic and
    Ornstein-Uhlenbeck transform is numpy's, bit for bit."""
    f = _controller(monkeypatch, False, mode="sdmrac", mc_samples=draws,
                    draw_correlation_time=tau).learner.features
    half = draws // 2
    for _ in range(5):
        old = f._noise.copy()
        f.resample(0.01)
        fresh = f._fresh_rows
        new = np.concatenate([fresh[:half], -fresh[:half], fresh[half:]])  # + the odd one
        if tau:
            rho = math.exp(-0.01 / tau)
            new = new * np.float32(math.sqrt(1.0 - rho * rho)) + np.float32(rho) * old
        np.testing.assert_array_equal(f._noise, new)


@pytest.mark.parametrize("reference", [False, True])
def test_noise_state_restores_the_same_future(monkeypatch, reference):
    """get_state, five steps, set_state, five steps: the same noise, on either path."""
    f = _controller(monkeypatch, reference, mode="sdmrac", mc_samples=7,
                    draw_correlation_time=0.05).learner.features
    f.resample(0.01)
    state = f.get_state()
    runs = []
    for _ in range(2):
        f.set_state(state)
        steps = []
        for _ in range(5):
            f.resample(0.01)
            steps.append(f._noise.copy())
        runs.append(np.array(steps))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_control_steps_match_the_reference(monkeypatch):
    """300 steps of the same inputs (no round yet): ``u_ad`` and ``W`` of both paths agree."""
    cores = [_controller(monkeypatch, ref, mode="sdmrac") for ref in (False, True)]
    rng = np.random.default_rng(0)
    worst_u = worst_w = 0.0
    for k in range(300):
        phi, p, r = rng.uniform(-0.5, 0.5, 3)
        evs = [core.evaluate(phi, p, r) for core in cores]
        worst_u = max(worst_u, abs(evs[0].u_ad - evs[1].u_ad),
                      abs(evs[0].u_ad_mean - evs[1].u_ad_mean))
        for core in cores:
            assert core.advance(phi, p, r, 0.01) is None
        worst_w = max(worst_w, float(np.max(np.abs(cores[0].W - cores[1].W))))
    assert worst_u < 1e-6 and worst_w < 1e-6


@pytest.mark.slow
def test_paper_run_tracks_as_the_reference(monkeypatch):
    """The paper run in process: RMS ``e_phi`` within 1 % of the numpy path's."""
    rms = []
    for reference in (False, True):
        if reference:
            monkeypatch.setenv(kernel.ENVIRONMENT, "numpy")
        else:
            monkeypatch.delenv(kernel.ENVIRONMENT, raising=False)
        data, info = run_inprocess(get_scenario("paper"), 0.01, {"mode": "sdmrac"})
        assert info["train_count"] > 0
        rms.append(float(np.sqrt(np.mean(data["controller.e_phi"] ** 2))))
    assert abs(rms[0] / rms[1] - 1.0) < 0.01


def test_a_compiler_that_fails_is_refused_in_one_line(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", "false")
    with pytest.raises(kernel_build.KernelError) as info:
        kernel_build.compile_kernel(tmp_path / kernel.LIBRARY_NAME)
    assert "\n" not in str(info.value) and "cannot build the controller's kernel" in str(info.value)


@pytest.mark.slow  # a fresh compile: half a minute
def test_the_cache_is_keyed_by_the_sources(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    path = kernel_build.cached_kernel()
    assert path.is_file() and kernel_build.kernel_digest()[:20] in str(path)
    assert kernel_build.cached_kernel() == path  # reused, not rebuilt
    assert path.stat().st_mtime == kernel_build.cached_kernel().stat().st_mtime


def test_a_bundled_package_finds_the_library_beside_the_fmu_binary(tmp_path):
    """The layout of a built FMU: the package in resources/, the library in binaries/."""
    fmu = tmp_path / "fmu"
    root = fmu_kernel.KERNEL_PACKAGE.parent
    for package, modules in (("fmu_controller", ("kernel.py", "kernel_build.py")),
                             ("fmu_common", ("errors.py",))):
        (fmu / "resources" / package).mkdir(parents=True)
        (fmu / "resources" / package / "__init__.py").write_text("")
        for module in modules:
            (fmu / "resources" / package / module).write_text((root / package / module).read_text())
    archive = tmp_path / "x.fmu"
    with zipfile.ZipFile(archive, "w") as z:
        z.writestr("modelDescription.xml", "")
    fmu_kernel.install_kernel(archive, 3)
    with zipfile.ZipFile(archive) as z:
        z.extractall(fmu)
    code = ("import fmu_controller.kernel as k; print(k.library_path()); "
            "print(k.library().sdmrac_feature_draws is not None)")
    done = subprocess.run([sys.executable, "-c", code], cwd=fmu / "resources",
                          capture_output=True, text=True, env={"PYTHONPATH": str(fmu / "resources")})
    assert done.returncode == 0, done.stderr
    where, loaded = done.stdout.split()
    assert where == str(fmu / "binaries" / "x86_64-linux" / kernel.LIBRARY_NAME) and loaded == "True"


@pytest.mark.parametrize("mode, draws", [("sdmrac", 10), ("sdmrac", 7), ("dmrac", 1)])
def test_the_law_in_the_kernel_matches_numpy(mode, draws):
    """``phi_mean``, ``u_ad``, ``u_ad_mean``, ``u_ad_std`` against the controller's numpy lines."""
    f = build_controller(ControllerConfig(mode=mode, mc_samples=draws)).learner.features
    rng = np.random.default_rng(1)
    for phi, p in rng.uniform(-1.0, 1.0, (10, 2)):
        W = rng.uniform(-2.0, 2.0, f.size)
        phi_mean, u_ad, u_ad_mean, u_ad_std = f.features_and_law(phi, p, W)
        d = f.features(phi, p)
        values = d @ W
        assert abs(u_ad - values[0]) < 1e-12
        np.testing.assert_allclose(phi_mean, d.mean(axis=0), rtol=0, atol=1e-14)
        assert abs(u_ad_mean - values.mean()) < 1e-12
        assert abs(u_ad_std - (values.std(ddof=1) if values.size > 1 else 0.0)) < 1e-12


def test_the_buffer_kernel_vector_equals_numpy(monkeypatch):
    """The RBF row of the independence test in C and in numpy: the same numbers to rounding
    (bit for bit on machines whose numpy exp is libm's; numpy's AVX-512 exp differs in the last
    bit), so the buffer admits and merges the same points."""
    from fmu_controller.buffer import KernelBuffer

    rng = np.random.default_rng(2)
    buffers = []
    for reference in (False, True):
        if reference:
            monkeypatch.setenv(kernel.ENVIRONMENT, "numpy")
        buffer = KernelBuffer(30, 0.05, 0.2)
        assert (buffer._rbf is None) == reference
        buffers.append(buffer)
    points = rng.uniform(-1.0, 1.0, (400, 2))
    for x in points:
        rows = [b._kx(x).copy() if b.size else None for b in buffers]
        if rows[0] is not None:
            np.testing.assert_allclose(rows[0], rows[1], rtol=1e-15, atol=0)
        assert [b.offer(x, float(x[0])) for b in buffers].count(True) in (0, 2)
    np.testing.assert_array_equal(buffers[0].x, buffers[1].x)
    np.testing.assert_allclose(buffers[0].kinv, buffers[1].kinv, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("merge", ["mean", "none"])
def test_the_buffer_merge_in_c_equals_numpy(monkeypatch, merge):
    """Samples folded into their nearest point by the C kernel and by the numpy lines of
    ``offer``: the same points, data, targets, counts and ``K^-1`` after 2000 samples, most of
    them merged; a merged point's data is the mean of its samples (closed form)."""
    from fmu_controller.buffer import KernelBuffer

    buffers = []
    for reference in (False, True):
        if reference:
            monkeypatch.setenv(kernel.ENVIRONMENT, "numpy")
        buffer = KernelBuffer(20, 0.05, 0.3, merge=merge)
        assert (buffer._merge_nearest is None) == reference
        buffers.append(buffer)
    rng = np.random.default_rng(7)
    for x in rng.uniform(-0.15, 0.15, (2000, 2)):
        assert len({b.offer(x, float(np.sin(3 * x[0]) + x[1])) for b in buffers}) == 1
    c, ref = buffers
    assert ref.size > 3 and (ref.merged.sum() > 1000) == (merge == "mean")
    for name in ("x", "y", "data_x", "merged"):
        np.testing.assert_array_equal(getattr(c, name), getattr(ref, name), err_msg=name)
    np.testing.assert_allclose(c.kinv, ref.kinv, rtol=1e-12, atol=1e-12)  # numpy's exp (above)

    lone = KernelBuffer(5, 0.05, 0.3, merge=merge)
    samples = np.array([0.1, -0.2]) + rng.uniform(-0.01, 0.01, (50, 2))
    targets = rng.uniform(-1.0, 1.0, 50)
    for x, y in zip(samples, targets):
        lone.offer(x, float(y))
    assert lone.size == 1
    if merge == "mean":
        np.testing.assert_allclose(lone.data_x[0], samples.mean(axis=0), rtol=0, atol=1e-15)
        assert lone.y[0] == pytest.approx(targets.mean(), abs=1e-14) and lone.merged[0] == 50
    else:
        np.testing.assert_array_equal(lone.data_x[0], samples[0])
        assert lone.y[0] == targets[0]


def test_the_law_step_in_c_equals_the_projected_law_inside_the_ball():
    """``W' = W + h Gamma s (d o phi_mean)`` in C, against the numpy law
    (:func:`integrate_projected`) and the closed form: bit for bit inside the inner ball,
    ``None`` (projected by numpy) once either end leaves it, a non-finite ``W'`` passed on."""
    from fmu_controller.projection import integrate_projected

    rng = np.random.default_rng(11)
    w_max, eps, h = 5.0, 0.1, 0.01
    inner = w_max ** 2 / (1.0 + eps)
    step = kernel.LawStep(11)
    inside = outside = 0
    for _ in range(400):
        W = rng.uniform(-1.0, 1.0, 11) * rng.uniform(0.0, 4.0)
        phi_mean, gamma_s = rng.uniform(-1.0, 1.0, 11), rng.uniform(-200.0, 200.0)
        d = None if rng.random() < 0.3 else rng.uniform(0.1, 2.0, 11)
        y = gamma_s * (phi_mean if d is None else d * phi_mean)
        got = step(W, phi_mean, d, gamma_s, h, inner)
        end = W + h * y
        if W @ W <= inner and end @ end <= inner:
            inside += 1
            W_new, w2, target = got
            np.testing.assert_array_equal(W_new, end)
            np.testing.assert_array_equal(W_new, integrate_projected(W, y, h, w_max, eps, 0.0, d))
            assert w2 == pytest.approx(end @ end, rel=1e-14)
            assert target == pytest.approx(phi_mean @ end, rel=1e-12, abs=1e-14)
        else:
            outside += 1
            assert got is None
    assert inside > 100 and outside > 100
    W_new, w2, _ = step(np.zeros(11), np.full(11, np.nan), None, 1.0, h, inner)
    assert np.isnan(W_new).all() and np.isnan(w2)


_RUNS_IN_ONE_PROCESS = """
import sys, json
from pathlib import Path
import numpy as np
from cosim.system import closed_loop
from fmu_common.scenarios import get_scenario
fmus = {k: Path(v) for k, v in json.loads(sys.argv[1]).items()}
for mode in sys.argv[2:]:  # each run extracts the FMUs anew and deletes them after it
    data = closed_loop(fmus, get_scenario("paper"), {"mode": mode}).run(8.0, 0.01).data
print(json.dumps([float(v) for v in data["controller.u_ad"]]))
"""


def test_a_process_running_one_cosimulation_after_another_keeps_the_kernel(fmus):
    """The FMU's package stays imported from the first extraction, which the master deletes
    after that run; a later S-DMRAC run in the same process (as in ``sdmrac compare``'s
    workers) still finds the kernel beside its own extraction, so it gives exactly the run of
    a fresh process (the numpy reference would differ in the last bits, and be slower)."""
    import json

    paths = json.dumps({role: str(path) for role, path in fmus.items()})

    def u_ad(*modes):
        done = subprocess.run([sys.executable, "-c", _RUNS_IN_ONE_PROCESS, paths, *modes],
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        return np.array(json.loads(done.stdout.splitlines()[-1]))

    alone = u_ad("sdmrac")
    assert np.count_nonzero(alone) > 700  # a run with its round at 5 s
    np.testing.assert_array_equal(u_ad("baseline", "sdmrac"), alone)


def test_a_library_that_does_not_load_leaves_the_numpy_reference(monkeypatch, tmp_path):
    """A kernel that this machine cannot load (here: not a shared library at all) is not an
    error at instantiation: the controller runs the numpy reference, and the reason is kept."""
    broken = tmp_path / kernel.LIBRARY_NAME
    broken.write_bytes(b"not an ELF file")
    monkeypatch.setattr(kernel, "_loaded", [])
    monkeypatch.setattr(kernel, "library_path", lambda: broken)
    assert kernel.library() is None and not kernel.available()
    assert str(broken) in kernel.load_error
    core = build_controller(ControllerConfig(mode="sdmrac"))
    assert core._law_step is None and core.learner.features.uses_blas
    monkeypatch.setenv(kernel.ENVIRONMENT, "numpy")
    reference = build_controller(ControllerConfig(mode="sdmrac"))
    for k in range(20):  # the same run as the requested reference, step by step
        x = (0.1 * np.sin(0.3 * k), 0.05 * np.cos(0.2 * k), 0.2)
        assert core.evaluate(*x).delta_a == reference.evaluate(*x).delta_a
        assert core.advance(*x, 0.01) is None and reference.advance(*x, 0.01) is None


@pytest.mark.parametrize("values", [{"mode": "mrac", "basis": "rbf"}, {"mode": "sdmrac"}])
def test_w_norm_is_the_same_number_after_a_restore(values):
    """``W_norm`` is numpy's ``W @ W`` whether the kernel or numpy made the step, so a core
    restored from a state reports the very norm of the core it was saved from."""
    core = build_controller(ControllerConfig(**values))
    rng = np.random.default_rng(4)
    for phi, p, r in rng.uniform(-0.5, 0.5, (300, 3)):
        core.evaluate(phi, p, r)
        assert core.advance(phi, p, r, 0.01) is None
        assert core.W_norm == math.sqrt(float(core.W @ core.W))  # what a restored core reads
    assert core._law_step is not None and core.W_norm > 0.0
    restored = build_controller(ControllerConfig(**values))
    restored.set_state(core.get_state())
    assert restored.W_norm == core.W_norm == float(np.sqrt(core.W @ core.W))
