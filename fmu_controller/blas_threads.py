"""One BLAS thread while the controller FMU computes, the host's setting restored on return.

Why: the controller's matrices are small (a ``(10, 100) @ (100, 200)`` product
per step, minibatches of 100 in a training round), so a second BLAS thread
gains nothing, and on a busy machine OpenBLAS's spinning worker threads fight
the host's own work (measured: docs/design.md, "Threads").  The FMU runs inside the host's
process and shares its numpy, so it cannot choose the threads at import time
(``OPENBLAS_NUM_THREADS`` is read once, before the host imported numpy).

How: :func:`one_blas_thread` wraps the work that runs products big enough for OpenBLAS to
split over threads: a training round and the swap-in after it (:mod:`fmu_controller.learner`),
the numpy reference path of the feature draws, the FMU's initialisation and state
callbacks; a control step without a round (the features by the C kernel, the law on
2- to 11-vectors) runs no such product and is not wrapped.  On
entry it sets each BLAS library of the process (found by ``threadpoolctl``)
that runs more than one thread to one, and on leaving it restores exactly
the counts it found, so after every FMI call the host's limits are what they
were.  The limit is reference-counted over the process (several instances,
or a host calling them from several threads): the first entry saves and
sets, the last exit restores.

Cost: ``threadpoolctl.threadpool_limits(1)`` re-scans the loaded libraries
at every use, which costs as much as many doSteps; the libraries are found
once per process instead, together with each OpenBLAS library's C functions
that read and set its thread count, so entering and leaving costs a few
microseconds (``benchmarks/blas_threads.py``; measured: docs/performance.md,
"Controller step").  Other BLAS libraries (MKL, BLIS, OpenBLAS on OpenMP) go through threadpoolctl.

Without ``threadpoolctl`` installed the callbacks run with the host's threads
and :func:`limiting_available` says so (the FMU logs a warning).
"""
from __future__ import annotations

import functools
import threading
from typing import Any, Callable, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

_lock = threading.Lock()
_depth = 0  # callbacks currently inside the limit, over all threads and instances
_libraries: list[Any] | None = None  # threadpoolctl's controllers of the BLAS libraries
#: (read the thread count, set it) of each library, C functions where they can be cached.
_counters: list[tuple[Callable[[], int], Callable[[int], Any]]] = []
_saved: list[tuple[Callable[[int], Any], int]] = []  # (set the count, the host's count) to restore
_missing = False  # threadpoolctl cannot be imported


def _blas_libraries() -> list[Any]:
    global _libraries, _missing
    if _libraries is None:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:
            _missing = True
            _libraries = []
        else:
            _libraries = list(ThreadpoolController().select(user_api="blas").lib_controllers)
            _counters.extend(_thread_counter(lib) for lib in _libraries)
    return _libraries


def _thread_counter(lib: Any) -> tuple[Callable[[], int], Callable[[int], Any]]:
    """``(get, set)`` of ``lib``'s thread count: OpenBLAS's own C functions (pthreads
    builds, whose count is process-wide), else threadpoolctl's property and setter."""
    symbol = getattr(lib, "_get_symbol", None)
    if (type(lib).__name__ == "OpenBLASController" and symbol is not None
            and getattr(lib, "threading_layer", None) != "openmp"):
        get, set_ = symbol("openblas_get_num_threads"), symbol("openblas_set_num_threads")
        if get is not None and set_ is not None:
            return get, set_
    return (lambda: lib.num_threads), lib.set_num_threads


def limiting_available() -> bool:
    """Whether BLAS threads can be limited (``threadpoolctl`` is installed)."""
    _blas_libraries()
    return not _missing


def enter() -> None:
    """Limit every BLAS library to one thread (the first of nested entries saves the counts)."""
    global _depth
    with _lock:
        if _depth == 0:
            if _libraries is None:
                _blas_libraries()
            for get, set_ in _counters:
                n = get()
                if n != 1:
                    set_(1)
                    _saved.append((set_, n))
        _depth += 1


def leave() -> None:
    """Undo :func:`enter`; the last one restores the host's counts."""
    global _depth
    with _lock:
        _depth -= 1
        if _depth == 0:
            while _saved:
                set_, n = _saved.pop()
                set_(n)


def one_blas_thread(method: F) -> F:
    """Decorator: run ``method`` within :func:`enter` / :func:`leave`."""
    @functools.wraps(method)
    def limited(*args: Any, **kwargs: Any) -> Any:
        enter()
        try:
            return method(*args, **kwargs)
        finally:
            leave()

    return limited  # type: ignore[return-value]
