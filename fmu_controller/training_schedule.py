"""Training rounds of the feature network, synchronous or in the background.

A round (:func:`~fmu_controller.training_round.train_round`) trains a copy of the
network and of its Adam state, so the features in use never change under
the controller's feet: the caller swaps the result in
(:class:`~fmu_controller.learner.DeepLearner`) or discards it.  A round whose
loss or parameters are not finite, or whose code raised, comes back with
``error`` set.  A round's result depends only on its inputs
(:mod:`fmu_controller.training_round`), whichever thread or process runs it.

``async`` runs the round in the background while stepping continues; at most
one round is in flight; :meth:`Trainer.collect` hands over its result,
waiting for it if needed (the learner collects it at a fixed simulated time,
``train_lag`` after the start, so results do not depend on the host's speed).
The round runs in a worker process (:mod:`fmu_controller.training_worker`), so
it takes the second core without contending for the stepping thread's
interpreter lock; a daemon thread waits for the reply.  Where no Python
executable can be found for the worker (Python embedded in a host program),
the round runs on that thread itself, with a shorter interpreter switch
interval (see :class:`_FastThreadSwitching`).  Both give the same result.
"""
from __future__ import annotations

import sys
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import training_worker
from .config import ControllerConfig
from .network import Architecture, FeatureNetwork
from .training_round import Adam, train_round, training_rng


@dataclass
class RoundResult:
    """Outcome of one training round."""

    index: int  # round number n, from 1
    started_at: float  # simulated time the round was started [s]
    points: int  # M, buffer points in the snapshot
    net: FeatureNetwork | None  # trained copy (None if the round failed)
    optimizer: Adam | None
    loss: float  # mean step loss (nan if failed before the first step)
    error: str | None = None  # why the round is rejected, None if accepted
    warning: str | None = None  # something the round found out (e.g. a fallback to the thread)


#: CPython's thread switch interval while a background round runs [s] (the default is 5 ms).
ASYNC_SWITCH_INTERVAL = 1e-4


class _FastThreadSwitching:
    """Lowers the interpreter's thread switch interval while background rounds run.

    The stepping thread runs Python almost all the time, and the training
    thread needs the GIL for the Python between two numpy operations (which
    release it).  At CPython's default 5 ms interval each side then waits up
    to 5 ms for the other: the trainer crawls, and a control step that has
    to wait stalls for milliseconds.  At 0.1 ms both progress and a step is
    delayed by at most about that much.  The interval is process-wide, so it
    is reference-counted over all learners and restored when the last round
    ends.
    """

    _lock = threading.Lock()
    _active = 0
    _saved = 0.005

    @classmethod
    def enter(cls) -> None:
        with cls._lock:
            if cls._active == 0:
                cls._saved = sys.getswitchinterval()
                sys.setswitchinterval(min(cls._saved, ASYNC_SWITCH_INTERVAL))
            cls._active += 1

    @classmethod
    def leave(cls) -> None:
        with cls._lock:
            cls._active -= 1
            if cls._active == 0:
                sys.setswitchinterval(cls._saved)


class Trainer:
    """Runs training rounds on copies of a network, in the caller's thread or a background one."""

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self.asynchronous = config.trainer == "async"
        self.rounds_started = 0
        self._thread: threading.Thread | None = None
        self._result: RoundResult | None = None
        self._stop = threading.Event()
        #: Interpreter of the worker process (async only; None: rounds run on the thread).
        self.worker_executable = training_worker.python_executable() if self.asynchronous else None
        self._worker: training_worker.WorkerProcess | None = None
        self._worker_problem = "no Python executable found for a worker process"
        self._switched = False  # the running round lowered the switch interval
        if self.worker_executable is not None:
            try:  # started now, so it is ready (numpy imported) when the first round falls due
                self._worker = training_worker.WorkerProcess(self.worker_executable)
            except training_worker.WorkerError as exc:
                self.worker_executable, self._worker_problem = None, str(exc)

    def describe(self) -> str:
        """Where rounds run, for the log."""
        if not self.asynchronous:
            return "training rounds run synchronously within doStep"
        if self.worker_executable is None:
            return f"training rounds run on a background thread ({self._worker_problem})"
        return f"training rounds run in a worker process ({self.worker_executable})"

    @property
    def busy(self) -> bool:
        """A background round is running."""
        return self._thread is not None and self._thread.is_alive()

    @property
    def idle(self) -> bool:
        """No round is running and no result waits to be collected: :meth:`start` may be called."""
        return not self.busy and self._result is None

    def start(self, net: FeatureNetwork, optimizer: Adam, W: np.ndarray,
              x: np.ndarray, y: np.ndarray, t: float) -> RoundResult | None:
        """Start a round on copies of ``net``/``optimizer`` with the head set to ``W``.

        Synchronous: returns the result.  Asynchronous: returns ``None``; the
        result comes from :meth:`collect`.  Refuses (``RuntimeError``) while a round
        is in flight or its result has not been collected.
        """
        if not self.idle:
            raise RuntimeError("a training round is already in flight")
        self.rounds_started += 1
        net_copy, opt_copy = net.copy(), optimizer.copy()
        net_copy.set_head(W)
        args = (self.rounds_started, t, net_copy, opt_copy, x.copy(), y.copy())
        if not self.asynchronous:
            return self._run(*args)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run_into_slot, args=args,
                                        name="s-dmrac-trainer", daemon=True)
        self._enter_switching()
        try:
            self._thread.start()
        except BaseException:
            self._leave_switching()
            raise
        return None

    def collect(self) -> RoundResult:
        """The result of the background round, waiting for it as long as it runs."""
        if self._thread is not None:
            self._thread.join()
        result, self._result, self._thread = self._result, None, None
        if result is None:
            raise RuntimeError("no training round to collect")
        return result

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` seconds for the background round; True if none is running."""
        if self._thread is not None:
            self._thread.join(timeout)
        return not self.busy

    def close(self, timeout: float) -> bool:
        """Stop a running round (the worker process is ended) and wait up to ``timeout`` s
        for the thread; True if it ended."""
        self._stop.set()
        if self._worker is not None:
            self._worker.stop()
            self._worker = None
        ended = self.wait(timeout)
        self._result = None
        return ended

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict[str, Any]:
        """Round counter and an uncollected result, as plain data (call after :meth:`wait`)."""
        if self.busy:
            raise RuntimeError("cannot capture the trainer state while a round is running")
        pending = None
        r = self._result
        if r is not None:
            pending = {"index": r.index, "started_at": r.started_at, "points": r.points,
                       "loss": r.loss, "error": r.error, "warning": r.warning,
                       "net": None if r.net is None else r.net.state_arrays(),
                       "optimizer": None if r.optimizer is None else r.optimizer.state_arrays()}
        return {"rounds_started": self.rounds_started, "pending": pending}

    def set_state(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`get_state`."""
        if self.busy:
            raise RuntimeError("cannot restore the trainer state while a round is running")
        p = state["pending"]
        result = None
        if p is not None:
            net = optimizer = None
            if p["net"] is not None:
                net = FeatureNetwork(Architecture.from_config(self.config), self.config.prior_sigma,
                                     dtype=self.config.training_precision)
                net.load_state_arrays(p["net"])
                optimizer = Adam(net.size, self.config.learning_rate, net.dtype)
                optimizer.load_state_arrays(p["optimizer"])
            result = RoundResult(int(p["index"]), float(p["started_at"]), int(p["points"]), net,
                                 optimizer, float(p["loss"]), p["error"], p.get("warning"))
        self.rounds_started = int(state["rounds_started"])
        self._result = result
        self._thread = None

    # ------------------------------------------------------------------ rounds
    def _run(self, index: int, t: float, net: FeatureNetwork, optimizer: Adam,
             x: np.ndarray, y: np.ndarray) -> RoundResult:
        try:
            loss, warning = self._train(index, net, optimizer, x, y)
            error = None
            if not np.isfinite(loss):
                error = "non-finite loss"
            elif not net.all_finite():
                error = "non-finite network parameters"
        except _RoundFailed as exc:
            return RoundResult(index, t, len(y), None, None, float("nan"), str(exc))
        except Exception as exc:  # reported as a rejected round, never raised into the step
            return RoundResult(index, t, len(y), None, None, float("nan"),
                               f"training raised {type(exc).__name__}: {exc}")
        return RoundResult(index, t, len(y), net, optimizer, loss, error, warning)

    def _train(self, index: int, net: FeatureNetwork, optimizer: Adam, x: np.ndarray,
               y: np.ndarray) -> tuple[float, str | None]:
        """:func:`train_round` here or in the worker process (``net``/``optimizer`` are
        updated); returns the loss and a warning if the round had to leave the worker."""
        if self.worker_executable is None:
            return self._train_here(index, net, optimizer, x, y), None
        try:
            if self._worker is None:  # the previous one ended during a round
                self._worker = training_worker.WorkerProcess(self.worker_executable)
                if self._stop.is_set():
                    raise training_worker.WorkerError("training stopped")
            reply = self._worker.train(training_worker.Request(
                self.config.as_dict(), index, net.theta, optimizer.state_arrays(), x, y))
        except training_worker.WorkerError as exc:
            never_worked = (self._worker is not None and self._worker.served == 0
                            and not exc.killed)
            self._worker = None  # a new one is started for the next round
            if not never_worked or self._stop.is_set():
                raise _RoundFailed(str(exc)) from None
            # A worker that never answered will not start to: train on this thread from now
            # on, this round too, so nothing is lost.
            self.worker_executable, self._worker_problem = None, str(exc)
            return self._train_here(index, net, optimizer, x, y), (
                f"the training worker process failed before its first round ({exc}); "
                f"training rounds run on a background thread from now on")
        if reply.error is not None or reply.theta is None or reply.optimizer is None:
            raise _RoundFailed(f"training raised {reply.error}")
        net.theta[...] = reply.theta
        optimizer.load_state_arrays(reply.optimizer)
        return reply.loss, None

    def _train_here(self, index: int, net: FeatureNetwork, optimizer: Adam, x: np.ndarray,
                    y: np.ndarray) -> float:
        return train_round(net, optimizer, x, y, self.config,
                           training_rng(self.config.seed, index), self._stop)

    def _enter_switching(self) -> None:
        # Only a training thread needs the interpreter often; a thread waiting for the worker
        # sleeps in a pipe read.
        self._switched = self.worker_executable is None
        if self._switched:
            _FastThreadSwitching.enter()

    def _leave_switching(self) -> None:
        if self._switched:
            self._switched = False
            _FastThreadSwitching.leave()

    def _run_into_slot(self, *args: Any) -> None:
        try:
            self._result = self._run(*args)
        finally:
            self._leave_switching()


class _RoundFailed(Exception):
    """A round that did not produce a network; the message says why."""
