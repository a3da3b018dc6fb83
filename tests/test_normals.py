"""The controller's standard normals (fmu_controller/normals.py, native/normals.c): the words,
the transform against an independent computation, the C code against its numpy reference,
the distribution, and the generator's state."""
from __future__ import annotations

import ctypes
import math

import numpy as np
import pytest
from scipy import stats

from fmu_controller import kernel
from fmu_controller.normals import R_MAX, StandardNormals, box_muller

needs_kernel = pytest.mark.skipif(kernel.library() is None, reason="no C kernel on this machine")


def _compiled(monkeypatch, seed) -> StandardNormals:
    monkeypatch.delenv(kernel.ENVIRONMENT, raising=False)
    normals = StandardNormals(np.random.default_rng(seed))
    assert normals.compiled
    return normals


@needs_kernel
def test_the_c_code_reads_the_words_of_random_raw(monkeypatch):
    """next_uint64 of the bitgen_t the kernel gets gives the words random_raw gives, and
    both advance the same generator."""
    normals = _compiled(monkeypatch, 7)
    raw = kernel.function("sdmrac_raw_words", None, ctypes.c_void_p, ctypes.c_void_p,
                          ctypes.c_long)
    bit_generator = normals.rng.bit_generator
    twin = np.random.PCG64()
    twin.state = bit_generator.state
    words = np.empty(1001, np.uint64)
    raw(normals.bitgen, words.ctypes.data, 500)
    words[500:] = bit_generator.random_raw(501)
    np.testing.assert_array_equal(words, twin.random_raw(1001))


def test_the_transform_is_box_muller_of_the_word_halves():
    """box_muller against the formula in Python's math, word by word, and at the ends:
    w = 0 gives u1 = 2^-32, u2 = 0, so (R_MAX, 0); the largest word u1 = 1, so (0, 0)."""
    words = np.random.default_rng(3).integers(0, 2 ** 64, 50, dtype=np.uint64, endpoint=False)
    words = np.concatenate([words, np.array([0, 2 ** 64 - 1, 2 ** 32, 2 ** 31], np.uint64)])
    z = box_muller(words).reshape(-1, 2)
    for w, (z0, z1) in zip(words.tolist(), z):
        u1, u2 = ((w >> 32) + 1) / 2.0 ** 32, (w & 0xFFFFFFFF) / 2.0 ** 32
        r = math.sqrt(-2.0 * math.log(u1))
        assert z0 == pytest.approx(r * math.cos(2.0 * math.pi * u2), rel=1e-14, abs=1e-14)
        assert z1 == pytest.approx(r * math.sin(2.0 * math.pi * u2), rel=1e-14, abs=1e-14)
    assert z[-4, 0] == pytest.approx(R_MAX, rel=1e-15) and z[-4, 1] == 0.0
    assert np.all(z[-3] == 0.0)
    assert R_MAX == pytest.approx(6.660, abs=1e-3)


@needs_kernel
@pytest.mark.parametrize("n", [1, 2, 3, 8, 255, 256, 257, 1551, 2_000_001])
def test_c_float32_normals_are_the_reference_to_a_float32_ulp(monkeypatch, n):
    """The same words in C and numpy: every value within one float32 spacing of the reference
    (the float64 values differ by a few double ulp, glibc's vector log/sin/cos against
    numpy's), all but at most 1e-5 of them bit for bit, and the generator advanced by the
    same ceil(n / 2) words."""
    normals = _compiled(monkeypatch, 11)
    bit_generator = normals.rng.bit_generator
    start = bit_generator.state
    got = np.empty(n, np.float32)
    normals.fill(got)
    after = bit_generator.state
    bit_generator.state = start
    want = np.empty(n, np.float32)
    normals.reference(want)
    assert bit_generator.state == after
    bit_generator.state = start
    bit_generator.random_raw((n + 1) // 2)
    assert bit_generator.state == after
    assert np.all(np.abs(got - want) <= np.spacing(np.abs(want)))
    assert np.mean(got == want) >= 1.0 - 1e-5
    assert np.abs(got).max() <= R_MAX


@needs_kernel
@pytest.mark.parametrize("n", [1, 7, 256, 1_000_001])
def test_c_float64_normals_are_the_reference_to_a_few_ulp(monkeypatch, n):
    """float64: within 1e-14 absolute (|z| <= 6.66, a few double ulp)."""
    normals = _compiled(monkeypatch, 12)
    start = normals.rng.bit_generator.state
    got = np.empty(n)
    normals.fill(got)
    normals.rng.bit_generator.state = start
    want = np.empty(n)
    normals.reference(want)
    assert np.abs(got - want).max() <= 1e-14


def _select(monkeypatch, path: str) -> None:
    """The compiled normals (skipped without the library) or the numpy reference."""
    if path == "compiled" and kernel.library() is None:
        pytest.skip("no C kernel on this machine")
    if path == "reference":
        monkeypatch.setenv(kernel.ENVIRONMENT, "numpy")
    else:
        monkeypatch.delenv(kernel.ENVIRONMENT, raising=False)


@pytest.mark.parametrize("path", ["compiled", "reference"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_normals_are_standard_normal(monkeypatch, path, dtype):
    """10^6 normals of a fixed seed: mean and variance within 5 standard errors of 0 and 1, the
    Kolmogorov-Smirnov test against scipy's normal does not reject (p > 0.01), the pairs of
    a word are uncorrelated, and the tails beyond 3 and 4 sigma have the normal's mass."""
    _select(monkeypatch, path)
    normals = StandardNormals(np.random.default_rng(2024))
    assert normals.compiled == (path == "compiled")
    n = 1_000_000
    z = np.empty(n, dtype)
    normals.fill(z)
    z = z.astype(np.float64)
    assert abs(z.mean()) < 5.0 / math.sqrt(n)
    assert abs(z.var() - 1.0) < 5.0 * math.sqrt(2.0 / n)
    assert stats.kstest(z, stats.norm.cdf).pvalue > 0.01
    assert abs(np.corrcoef(z[0::2], z[1::2])[0, 1]) < 5.0 / math.sqrt(n / 2)
    for k in (3.0, 4.0):
        expected = 2.0 * stats.norm.sf(k) * n
        assert abs(np.sum(np.abs(z) > k) - expected) < 5.0 * math.sqrt(expected)


@pytest.mark.parametrize("path", ["compiled", "reference"])
def test_a_seed_and_a_saved_state_fix_the_numbers(monkeypatch, path):
    """The same seed gives the same numbers; saving the generator's state, drawing, restoring
    and drawing again gives the same numbers again, also across odd counts."""
    _select(monkeypatch, path)

    def draw(normals, counts):
        out = []
        for n in counts:
            z = np.empty(n, np.float32)
            normals.fill(z)
            out.append(z)
        return np.concatenate(out)

    a, b = (StandardNormals(np.random.default_rng(5)) for _ in range(2))
    np.testing.assert_array_equal(draw(a, [3, 310, 1]), draw(b, [3, 310, 1]))
    state = a.rng.bit_generator.state
    first = draw(a, [7, 1550])
    a.rng.bit_generator.state = state
    np.testing.assert_array_equal(draw(a, [7, 1550]), first)


def test_bad_generators_and_arrays_are_refused():
    with pytest.raises(TypeError, match="PCG64"):
        StandardNormals(np.random.Generator(np.random.MT19937(1)))
    normals = StandardNormals(np.random.default_rng(1))
    for bad in (np.empty(4, np.int64), np.empty((4, 4), np.float32)[:, 0],
                np.empty(3, np.float16)):
        with pytest.raises(ValueError, match="C-contiguous float32 or float64"):
            normals.fill(bad)


@needs_kernel
def test_the_baseline_code_gives_the_same_normals(monkeypatch):
    """The SSE2 code (the one a CPU without x86-64-v3 runs) against the numpy reference, as
    the code this CPU runs: within 1e-14, and it advances the generator alike."""
    normals = _compiled(monkeypatch, 13)
    baseline = kernel.function("sdmrac_normals_baseline_f64", None, ctypes.c_void_p,
                               ctypes.c_void_p, ctypes.c_long)
    bit_generator = normals.rng.bit_generator
    start = bit_generator.state
    got = np.empty(100_001)
    baseline(normals.bitgen, got.ctypes.data, got.size)
    after = bit_generator.state
    bit_generator.state = start
    want = np.empty(got.size)
    normals.reference(want)
    assert bit_generator.state == after
    assert np.abs(got - want).max() <= 1e-14
