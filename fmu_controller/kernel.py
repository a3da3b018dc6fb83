"""The compiled kernels of the controller (``fmu_controller/native/*.c``), through ctypes.

Every ``*.c`` of ``native/`` is compiled into one shared library, :data:`LIBRARY_NAME`:

- in an FMU, ``sdmrac build`` ships it in the FMU's ``binaries/<platform>/`` beside the
  native loader (:mod:`cosim.kernel_build`), and it is found there, relative to the bundled
  package (``resources/../binaries/<platform>/``);
- in the source tree it is compiled on first use into a cache keyed by the sources' digest
  (:func:`fmu_controller.kernel_build.cached_kernel`), for the tests and the in-process loop.

The numpy code the kernels replace stays the reference implementation: the environment
variable :data:`ENVIRONMENT` set to ``numpy`` selects it (checked when a network is frozen
for the control step), and so does a machine without the library.  The kernels take
numpy's random numbers, drawn in the same order, so a seed fixes a run on either path: the
standard normals are made from the raw words of numpy's generator, in C
(``native/normals.c``) or by their numpy reference (:mod:`fmu_controller.normals`), which
agree to a few double ulp (in float32 but for a rare last bit).

:class:`FeatureKernel` evaluates the ``N`` feature draws of a control step and the law's
adaptive element (``native/features.c``), :class:`NoiseStep` draws and makes the next step's
noise, :class:`RbfRow` the kernel vector of the buffer's independence test and
:class:`NearestMerge` the buffer's common case, a sample folded into its nearest point
(``native/buffer.c``), :class:`LawStep` the law's update of ``W`` inside the projection's inner
ball (``native/law.c``).
"""
from __future__ import annotations

import ctypes
import functools
import os
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .kernel_build import LIBRARY_NAME, KernelError, cached_kernel

#: ``SDMRAC_KERNEL=numpy`` selects the numpy reference implementation.
ENVIRONMENT = "SDMRAC_KERNEL"
#: The binaries folders of x86-64 Linux in FMI 2.0 and FMI 3.0.
PLATFORM_FOLDERS = ("linux64", "x86_64-linux")
#: Layers and output padding of ``native/features.c`` (``MAX_LAYERS``, ``BLOCK``).
MAX_LAYERS = 8
BLOCK = 16

_ACTIVATION_CODES = {"tanh": 0, "relu": 1}


def reference_requested() -> bool:
    """Whether :data:`ENVIRONMENT` asks for the numpy reference implementation."""
    return os.environ.get(ENVIRONMENT, "").strip().lower() == "numpy"


def library_path() -> Path | None:
    """Where the library is: beside the FMU's binary when this package is bundled in an FMU,
    else the source tree's build cache (compiled on demand); ``None`` if there is none.

    A bundled package looks in every extraction of its FMU that still exists: the folder it
    was imported from, and the folders :func:`fmu_common.provenance.attach` adds to the
    package's ``__path__`` at each instantiation.  A host that runs one co-simulation after
    another in a process (``sdmrac compare``'s workers) deletes the first extraction while
    the package stays imported from it."""
    package = sys.modules.get(__package__ or "")
    folders = [Path(__file__).resolve().parent,
               *(Path(p) for p in getattr(package, "__path__", ()))]
    bundled = False
    for folder in folders:
        for parent in folder.parents:
            if parent.name == "resources":  # <fmu>/resources/.../fmu_controller
                bundled = True
                for platform_folder in PLATFORM_FOLDERS:
                    path = parent.parent / "binaries" / platform_folder / LIBRARY_NAME
                    if path.is_file():
                        return path
                break
    if bundled:
        return None
    return _source_tree_library()


@functools.lru_cache(maxsize=1)
def _source_tree_library() -> Path | None:
    try:  # the source tree: compiled on demand, once per process
        return cached_kernel()
    except KernelError:
        return None


_loaded: list[ctypes.CDLL] = []  # the library once loaded (its mapping outlives its file)
#: Why the library found last could not be loaded (``None``: it could, or none was found).
load_error: str | None = None


def library() -> ctypes.CDLL | None:
    """The loaded library, or ``None`` where it is missing or cannot be loaded on this machine
    (an FMU copied to a system without glibc's libmvec, say: the numpy reference runs, and
    :data:`load_error` says why).  A missing library is looked for again at the next call: a
    later instantiation may bring an extraction that has it."""
    global load_error
    if not _loaded:
        path = library_path()
        if path is None:
            return None
        try:
            _loaded.append(ctypes.CDLL(str(path)))
        except OSError as exc:
            load_error = f"{path}: {exc}"
            return None
        load_error = None
    return _loaded[0]


def function(name: str, restype: Any, *argtypes: Any) -> Any:
    """The library's function ``name`` with its C signature set (each binding declares the
    signatures of the functions it calls); the library must be there (:func:`available`)."""
    call = getattr(library(), name)
    call.restype, call.argtypes = restype, list(argtypes)
    return call


def available() -> bool:
    """Whether the kernels are used: the library is there and numpy is not requested."""
    return not reference_requested() and library() is not None


class _FeatureNet(ctypes.Structure):
    """``FeatureNet`` of ``native/features.c``."""

    _fields_ = [("n_layers", ctypes.c_int), ("bayesian", ctypes.c_int),
                ("activation", ctypes.c_int),
                ("n_in", ctypes.c_int * MAX_LAYERS), ("n_out", ctypes.c_int * MAX_LAYERS),
                ("pad", ctypes.c_int * MAX_LAYERS),
                ("mu", ctypes.c_void_p * MAX_LAYERS), ("mu_b", ctypes.c_void_p * MAX_LAYERS),
                ("var", ctypes.c_void_p * MAX_LAYERS), ("var_b", ctypes.c_void_p * MAX_LAYERS)]


Layer = tuple[np.ndarray, np.ndarray, "np.ndarray | None", "np.ndarray | None"]


class FeatureKernel:
    """The feature layers of :class:`fmu_controller.network.NumpyFeatures` in the layout of
    ``native/features.c`` (weights ``(in, pad)``, outputs zero-padded to a multiple of
    :data:`BLOCK`), evaluated by ``sdmrac_feature_draws``.

    :meth:`create` returns ``None`` where the kernel does not apply (float64 networks, more
    than :data:`MAX_LAYERS` layers, the reference requested, no library).
    """

    def __init__(self, layers: Sequence[Layer], activation: str) -> None:
        self._call = function("sdmrac_feature_draws", ctypes.c_int, ctypes.c_void_p,
                              ctypes.c_double, ctypes.c_double, ctypes.c_int, ctypes.c_void_p,
                              ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                              ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p)
        bayesian = layers[0][2] is not None
        self._keep: list[np.ndarray] = []  # the padded arrays the structure points into
        net = _FeatureNet(n_layers=len(layers), bayesian=int(bayesian),
                          activation=_ACTIVATION_CODES[activation])
        for i, (w_t, b, var_t, var_b) in enumerate(layers):
            n_in, n_out = w_t.shape
            pad = -(-n_out // BLOCK) * BLOCK
            net.n_in[i], net.n_out[i], net.pad[i] = n_in, n_out, pad
            for name, value in (("mu", w_t), ("mu_b", b), ("var", var_t), ("var_b", var_b)):
                if value is None:
                    continue
                padded = np.zeros(value.shape[:-1] + (pad,), np.float32)
                padded[..., :n_out] = value
                self._keep.append(padded)
                getattr(net, name)[i] = padded.ctypes.data
        self._net = net
        self._net_ptr = ctypes.addressof(net)
        self.bayesian = bayesian
        self.features = layers[-1][0].shape[1]
        self._stride = max(int(net.pad[i]) for i in range(len(layers)))
        self._draws = 0
        self._noises: list[np.ndarray] | None = None
        # the law's weights (copied in) and results, at fixed addresses
        self._w, self._mean, self._element = (np.empty(self.features + 1),
                                              np.empty(self.features + 1), np.empty(3))
        self._w_ptr, self._mean_ptr, self._element_ptr = (
            self._w.ctypes.data, self._mean.ctypes.data, self._element.ctypes.data)

    @classmethod
    def create(cls, layers: Sequence[Layer], activation: str) -> "FeatureKernel | None":
        lib = None if reference_requested() else library()
        if (lib is None or not layers or len(layers) > MAX_LAYERS or layers[0][0].shape[0] != 2
                or any(a is not None and a.dtype != np.float32 for layer in layers for a in layer)
                or activation not in _ACTIVATION_CODES):
            return None
        return cls(layers, activation)

    def basis_draws(self, phi: float, p: float, noises: list[np.ndarray]) -> np.ndarray:
        """``[h_{L+1}, 1]`` at ``x = (phi, p)`` for the noise rows ``noises[l]`` ``(N, n_l)``
        (float32, rows of one stride each; none for deterministic layers): ``(N, k + 1)``
        float64, as :meth:`fmu_controller.network.NumpyFeatures.basis_draws` computes it.

        The pointers into ``noises`` are kept while the same list is passed: the control step
        passes its noise views (fixed arrays, refilled in place) at every step."""
        if noises is not self._noises:
            self._bind(noises)
        if self._call(self._net_ptr, phi, p, self._draws, self._noise_ptrs, self._noise_strides,
                      self._out_ptr, self._work_ptr, None, None, None):
            raise ValueError("the feature kernel rejected the network's layout")
        return self._out.copy()

    def draws_and_law(self, phi: float, p: float, noises: list[np.ndarray],
                      W: np.ndarray) -> tuple[np.ndarray, float, float, float]:
        """:meth:`basis_draws` and, in the same call, the MRAC law's adaptive element for the
        weights ``W`` ``(k + 1,)``: ``(phi_mean, u_ad, u_ad_mean, u_ad_std)`` as
        :meth:`fmu_controller.controller.AdaptiveController.evaluate` computes them in numpy
        (``phi_mean`` the mean of the draws, ``u_ad = W^T Phi_1``, ``u_ad_std`` the sample
        standard deviation of ``W^T Phi_i``)."""
        if noises is not self._noises:
            self._bind(noises)
        self._w[...] = W
        if self._call(self._net_ptr, phi, p, self._draws, self._noise_ptrs, self._noise_strides,
                      self._out_ptr, self._work_ptr, self._w_ptr, self._mean_ptr,
                      self._element_ptr):
            raise ValueError("the feature kernel rejected the network's layout")
        u_ad, u_ad_mean, u_ad_std = self._element.tolist()
        return self._mean.copy(), u_ad, u_ad_mean, u_ad_std

    def _bind(self, noises: list[np.ndarray]) -> None:
        draws = noises[0].shape[0] if noises else 1
        if noises and (not self.bayesian or len(noises) != self._net.n_layers):
            raise ValueError(f"{len(noises)} noise layers for {self._net.n_layers} layers")
        for eps in noises:
            if eps.dtype != np.float32 or eps.shape[0] != draws or eps.strides[1] != 4:
                raise ValueError("the feature kernel needs float32 noise rows of unit stride")
        self._noise_ptrs = (ctypes.c_void_p * MAX_LAYERS)(*[e.ctypes.data for e in noises])
        self._noise_strides = (ctypes.c_long * MAX_LAYERS)(*[e.strides[0] // 4 for e in noises])
        if draws != self._draws:
            self._draws = draws
            self._out = np.empty((draws, self.features + 1))
            self._work = np.empty((3 * draws + 2) * self._stride, np.float32)
            self._out_ptr, self._work_ptr = self._out.ctypes.data, self._work.ctypes.data
        self._noises = noises


class NoiseStep:
    """``sdmrac_noise_step`` bound to the standard normals ``normals`` (their generator), the
    noise ``(N, width)`` and the rows of fresh normals (``N // 2``, one more for an odd ``N``),
    both float32 arrays kept for the run: :meth:`__call__` draws the fresh normals
    (:mod:`fmu_controller.normals`) and makes the next step's noise in place, antithetic
    pairs, then with ``correlated`` ``c new + rho old`` in float32, in one call
    (:meth:`fmu_controller.learner.DeepFeatures.resample`, its reference)."""

    def __init__(self, normals: Any, noise: np.ndarray, fresh: np.ndarray) -> None:
        if (noise.dtype != np.float32 or fresh.dtype != np.float32 or not noise.flags.c_contiguous
                or not fresh.flags.c_contiguous or fresh.shape != (noise.shape[0] // 2
                                                                   + noise.shape[0] % 2,
                                                                   noise.shape[1])):
            raise ValueError("the noise kernel needs C-contiguous float32 noise and fresh rows")
        self._call = function("sdmrac_noise_step", None, ctypes.c_void_p, ctypes.c_void_p,
                              ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.c_int,
                              ctypes.c_float, ctypes.c_float)
        self._args = (normals.bitgen, noise.ctypes.data, fresh.ctypes.data, noise.shape[0],
                      noise.shape[1])
        self._lock = normals.lock
        self._keep = (normals, noise, fresh)

    def __call__(self, correlated: bool, c: float, rho: float) -> None:
        with self._lock:
            self._call(*self._args, correlated, c, rho)


class RbfRow:
    """``sdmrac_rbf_row`` bound to a buffer's stored points ``(rows, 2)`` and its output row
    (float64 arrays kept for the run): :meth:`__call__` writes ``exp(-|x_j - x|^2 / (2 w^2))``
    of the first ``m`` points into the row (:meth:`fmu_controller.buffer.KernelBuffer._kx`, its
    reference)."""

    def __init__(self, points: np.ndarray, out: np.ndarray, inv_2w2: float) -> None:
        if (points.dtype != np.float64 or out.dtype != np.float64 or points.ndim != 2
                or points.shape[1] != 2 or not points.flags.c_contiguous
                or not out.flags.c_contiguous or out.shape[0] < points.shape[0]):
            raise ValueError("the RBF kernel needs C-contiguous float64 points (n, 2) and a row")
        self._call = function("sdmrac_rbf_row", None, ctypes.c_void_p, ctypes.c_int,
                              ctypes.c_double, ctypes.c_double, ctypes.c_double, ctypes.c_void_p)
        self._points, self._out, self._neg = points.ctypes.data, out.ctypes.data, -inv_2w2
        self._keep = (points, out)

    def __call__(self, m: int, x0: float, x1: float) -> None:
        self._call(self._points, m, x0, x1, self._neg, self._out)


class _BufferArrays(ctypes.Structure):
    """``BufferArrays`` of ``native/buffer.c``."""

    _fields_ = [("points", ctypes.c_void_p), ("data_x", ctypes.c_void_p),
                ("targets", ctypes.c_void_p), ("counts", ctypes.c_void_p),
                ("out", ctypes.c_void_p), ("neg_inv_2w2", ctypes.c_double),
                ("diag", ctypes.c_double), ("eps_tol", ctypes.c_double),
                ("merge_mean", ctypes.c_int)]


class NearestMerge:
    """``sdmrac_buffer_merge_nearest`` bound to a buffer's arrays (float64, kept for the run):
    the stored points ``(rows, 2)``, the data points ``(rows, 2)``, the targets and the merge
    counts ``(rows,)``, and the kernel row.  :meth:`__call__` folds the sample ``(x, y)`` into
    the nearest of the first ``m`` points if that point alone explains it, and returns its
    index, else ``-1`` with the kernel row written (:meth:`fmu_controller.buffer.KernelBuffer.offer`,
    its reference)."""

    def __init__(self, points: np.ndarray, data_x: np.ndarray, targets: np.ndarray,
                 counts: np.ndarray, out: np.ndarray, inv_2w2: float, diag: float,
                 eps_tol: float, merge_mean: bool) -> None:
        arrays = (points, data_x, targets, counts, out)
        if (any(a.dtype != np.float64 or not a.flags.c_contiguous for a in arrays)
                or points.shape != data_x.shape or points.ndim != 2 or points.shape[1] != 2
                or not targets.shape == counts.shape == out.shape == (points.shape[0],)):
            raise ValueError("the buffer kernel needs C-contiguous float64 points and data (n, 2) "
                             "and rows (n,)")
        self._call = function("sdmrac_buffer_merge_nearest", ctypes.c_int, ctypes.c_void_p,
                              ctypes.c_int, ctypes.c_double, ctypes.c_double, ctypes.c_double)
        self._arrays = _BufferArrays(*(a.ctypes.data for a in arrays), -inv_2w2, diag, eps_tol,
                                     int(merge_mean))
        self._ptr = ctypes.addressof(self._arrays)
        self._keep = arrays

    def __call__(self, m: int, x0: float, x1: float, y: float) -> int:
        return self._call(self._ptr, m, x0, x1, y)


class _LawArrays(ctypes.Structure):
    """``LawArrays`` of ``native/law.c``."""

    _fields_ = [("W", ctypes.c_void_p), ("phi_mean", ctypes.c_void_p), ("d", ctypes.c_void_p),
                ("W_new", ctypes.c_void_p), ("out", ctypes.c_void_p), ("m", ctypes.c_int)]


class LawStep:
    """``sdmrac_law_step`` for ``m`` weights, on arrays of its own (the caller's are copied in:
    a copy costs less than a pointer taken through ctypes): :meth:`__call__` is the law's step
    ``W' = W + h (Gamma s) (d o phi_mean)`` inside the projection's inner ball
    (:meth:`fmu_controller.controller.AdaptiveController.advance` and
    :func:`fmu_controller.projection.integrate_projected`, its reference)."""

    def __init__(self, m: int) -> None:
        self._call = function("sdmrac_law_step", ctypes.c_int, ctypes.c_void_p, ctypes.c_double,
                              ctypes.c_double, ctypes.c_double)
        self._W, self._phi_mean, self._d, self._W_new = (np.empty(m) for _ in range(4))
        self._out = np.empty(2)
        self._d[...] = 1.0
        self._d_of: np.ndarray | None = None  # the gain scale copied into _d (None: D = I)
        self._arrays = _LawArrays(*(a.ctypes.data for a in (self._W, self._phi_mean, self._d,
                                                            self._W_new, self._out)), m)
        self._ptr = ctypes.addressof(self._arrays)

    def __call__(self, W: np.ndarray, phi_mean: np.ndarray, d: np.ndarray | None,
                 gamma_s: float, h: float, inner: float) -> tuple[np.ndarray, float, float] | None:
        """``(W', |W'|^2, phi_mean^T W')`` if both ends are in the ball ``|W|^2 <= inner`` (or
        ``W'`` is not finite), else ``None`` (the projection is needed); ``d = None`` is
        ``D = I``."""
        if d is not self._d_of:  # the gain scale changes at swaps only
            self._d[...] = 1.0 if d is None else d
            self._d_of = d
        self._W[...] = W
        self._phi_mean[...] = phi_mean
        if not self._call(self._ptr, gamma_s, h, inner):
            return None
        w2, target = self._out.tolist()
        return self._W_new.copy(), w2, target
