"""Standard normals of the controller: Box-Muller on the raw words of a numpy ``Generator``.

The feature noise of every control step (:class:`fmu_controller.learner.DeepFeatures`) and the
noise of every training step (:func:`fmu_controller.training_round.train_round`) are standard
normals made from the 64-bit words of the generator's bit generator (PCG64, as
``numpy.random.default_rng`` makes it), one word per pair: with ``hi = w >> 32`` and
``lo = w mod 2^32``::

    u1 = (hi + 1) 2^-32 in (0, 1],  u2 = lo 2^-32 in [0, 1),
    z0 = sqrt(-2 ln u1) cos(2 pi u2),  z1 = sqrt(-2 ln u1) sin(2 pi u2)

in float64, written ``z0, z1`` of each word in turn (rounded to float32 for float32 output); an
odd count takes ``z0`` of one more word.  The tail is truncated at ``|z| <= sqrt(64 ln 2) =
6.66`` (the smallest ``u1`` is ``2^-32``), the normal's mass ``P(|Z| > 6.66) = 2.7e-11``.

Why not ``Generator.standard_normal``: numpy's ziggurat costs about 10 ns a normal, a fifth of a
control step and a third of a training round; the compiled Box-Muller (``native/normals.c``,
glibc's vector ``log`` and ``sincos``) costs about 4 ns, half of it the generator's words
(measured: benchmarks/normals.py).
The words still come from numpy's generator in the order of the calls, so a seed fixes a run
and the generator's state (``bit_generator.state``) saves and restores it exactly.

:meth:`StandardNormals.reference` is the numpy implementation of the same transform (the
words from ``bit_generator.random_raw``), used with ``SDMRAC_KERNEL=numpy`` or without the
library; its float64 ``log``/``sin``/``cos`` and glibc's vector ones differ by a few double
ulp, so the two agree to about ``1e-15`` in float64 and, rounded to float32, but for a rare
last-bit difference (tests/test_normals.py).
"""
from __future__ import annotations

import ctypes
import functools
from typing import Any

import numpy as np

from . import kernel

#: The bit generator whose next_uint64 equals its random_raw (the reference's words).
BIT_GENERATOR = np.random.PCG64
#: The largest ``|z|``: ``sqrt(-2 ln 2^-32)``.
R_MAX = float(np.sqrt(64.0 * np.log(2.0)))
_TWO_PI = 2.0 * np.pi
_P = ctypes.c_void_p


@functools.lru_cache(maxsize=None)
def _compiled() -> dict[np.dtype, Any]:
    return {np.dtype(np.float32): kernel.function("sdmrac_normals_f32", None, _P, _P, ctypes.c_long),
            np.dtype(np.float64): kernel.function("sdmrac_normals_f64", None, _P, _P, ctypes.c_long)}


def box_muller(words: np.ndarray) -> np.ndarray:
    """The pairs ``(z0, z1)`` of the uint64 ``words`` (module docstring), float64, interleaved:
    ``2 len(words)`` normals."""
    hi = (words >> np.uint64(32)).astype(np.float64)
    lo = (words & np.uint64(0xFFFFFFFF)).astype(np.float64)
    r = np.sqrt(-2.0 * np.log((hi + 1.0) * 2.0 ** -32))
    angle = (lo * 2.0 ** -32) * _TWO_PI
    z = np.empty((words.size, 2))
    np.multiply(r, np.cos(angle), out=z[:, 0])
    np.multiply(r, np.sin(angle), out=z[:, 1])
    return z.reshape(-1)


class StandardNormals:
    """Standard normals from the generator ``rng`` (module docstring): :meth:`fill` writes them
    into float32 or float64 arrays, in C where :func:`fmu_controller.kernel.available` (as
    of construction), else by :meth:`reference`.

    The calls hold the bit generator's lock, as numpy's own methods do.
    """

    def __init__(self, rng: np.random.Generator) -> None:
        bit_generator = rng.bit_generator
        if type(bit_generator) is not BIT_GENERATOR:
            raise TypeError(f"the controller's normals need a {BIT_GENERATOR.__name__} bit "
                            f"generator (numpy.random.default_rng), not "
                            f"{type(bit_generator).__name__}")
        self.rng = rng
        self.lock = bit_generator.lock
        #: The address of the ``bitgen_t`` of ``rng`` (``native/kernel.h``).
        self.bitgen: int = bit_generator.ctypes.bit_generator.value
        self.compiled = kernel.available()
        self._calls = _compiled() if self.compiled else None

    def fill(self, out: np.ndarray) -> None:
        """Fill the C-contiguous float32 or float64 array ``out`` with standard normals."""
        if (out.dtype not in (np.float32, np.float64) or not out.flags.c_contiguous
                or not out.flags.writeable):
            raise ValueError(f"standard normals go into a writeable C-contiguous float32 or "
                             f"float64 array, not a {out.dtype} array of strides {out.strides}")
        if self._calls is None:
            self.reference(out)
            return
        with self.lock:
            self._calls[out.dtype](self.bitgen, out.ctypes.data, out.size)

    def reference(self, out: np.ndarray) -> None:
        """:meth:`fill` in numpy: the same words (``random_raw``), the same transform."""
        n = out.size
        words = self.rng.bit_generator.random_raw((n + 1) // 2)
        out.reshape(-1)[...] = box_muller(words)[:n]
