"""Training rounds of the feature network, synchronous or in the background.

A round (:func:`~fmu_controller.training_round.train_round`) trains a copy of the
network and of its Adam state, so the features in use never change under
the controller's feet: the caller swaps the result in
(:class:`~fmu_controller.learner.DeepLearner`) or discards it.  A round whose
loss or parameters are not finite, or whose code raised, comes back with
``error`` set.  A round's result depends only on its inputs, the
configuration it started with included (:mod:`fmu_controller.training_round`),
whichever thread or process runs it, bit for bit.

``async`` runs the round in the background while stepping continues; at most
one round is in flight; :meth:`Trainer.collect` hands over its result at a
fixed simulated time (the learner collects it ``train_lag`` after the start,
so results do not depend on the host's speed).  The round runs in a worker
process (:mod:`fmu_controller.training_worker`), so it takes the second core
without contending for the stepping thread's interpreter lock; a daemon
thread waits for the reply.

When the worker has not answered by then (a busy machine, a slow second
core, a worker that died), :meth:`Trainer.collect` does not just wait: it
computes the same round itself, checking between two Adam steps whether the
worker's reply has come, and takes whichever is complete first.  The two are
the same numbers, so the outcome is deterministic, and a swap-in never waits
longer than computing the round takes, which is what the ``sync`` trainer
spends at every round: ``async`` is never much slower than ``sync`` and
usually waits not at all.  The worker then finishes the round nobody needs
before it takes the next one (cheaper than restarting it).

Where no Python executable can be found for the worker (Python embedded in a
host program), the round runs on a daemon thread of this process, with a
shorter interpreter switch interval (see :class:`_FastThreadSwitching`), and
the swap-in waits for it (computing it a second time on the same
interpreter would only slow both).  Both give the same result.
"""
from __future__ import annotations

import sys
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fmu_common.state_schema import Schema, finite, integer, optional, real, record, text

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


@dataclass
class _Round:
    """One round in flight: its inputs (kept unchanged for a computation on this thread) and,
    once the background is done with it, its result."""

    index: int
    started_at: float
    config: ControllerConfig
    net: FeatureNetwork
    optimizer: Adam
    x: np.ndarray
    y: np.ndarray
    result: RoundResult | None = None
    worker_failed: bool = False  # the result is an error of the worker, not of the round
    done: threading.Event = field(default_factory=threading.Event)
    thread: threading.Thread | None = None


class Trainer:
    """Runs training rounds on copies of a network, in the caller's thread or in the background."""

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self.asynchronous = config.trainer == "async"
        self.rounds_started = 0
        #: Rounds that :meth:`collect` computed on its own thread (the worker had not answered
        #: in time, or had died).
        self.rounds_here = 0
        self._round: _Round | None = None
        self._abandoned: threading.Thread | None = None  # still reading a reply nobody needs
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
        return self._round is not None and not self._round.done.is_set()

    @property
    def idle(self) -> bool:
        """No round is in flight or waits to be collected: :meth:`start` may be called."""
        return self._round is None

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
        rnd = _Round(self.rounds_started, t, self.config, net_copy, opt_copy, x.copy(), y.copy())
        if not self.asynchronous:
            return self._run(rnd, net_copy, opt_copy)
        self._stop.clear()
        rnd.thread = threading.Thread(target=self._background, args=(rnd, self._abandoned),
                                      name="s-dmrac-trainer", daemon=True)
        self._abandoned = None
        self._enter_switching()
        try:
            rnd.thread.start()
        except BaseException:
            self._leave_switching()
            raise
        self._round = rnd
        return None

    def collect(self) -> RoundResult:
        """The result of the background round: the worker's if it has come, else computed on
        this thread (module docstring)."""
        rnd, self._round = self._round, None
        if rnd is None:
            raise RuntimeError("no training round to collect")
        if not rnd.done.is_set() and self.worker_executable is not None:
            self.rounds_here += 1
            net, optimizer = rnd.net.copy(), rnd.optimizer.copy()
            result = self._run(rnd, net, optimizer, here=True, stop=rnd.done)
            if not rnd.done.is_set():  # complete before the worker's reply
                self._abandoned = rnd.thread
                return result
            self.rounds_here -= 1  # the worker's reply came first after all
        if rnd.thread is not None:
            rnd.thread.join()
        if rnd.worker_failed:  # the worker died: the round itself is fine, compute it here
            self.rounds_here += 1
            return self._run(rnd, rnd.net.copy(), rnd.optimizer.copy(), here=True)
        return rnd.result

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` seconds for the background round; True if none is running."""
        rnd = self._round
        if rnd is not None and rnd.thread is not None:
            rnd.thread.join(timeout)
        return not self.busy

    def close(self, timeout: float) -> bool:
        """Stop a running round (the worker process is ended) and wait up to ``timeout`` s
        for the thread; True if it ended."""
        self._stop.set()
        if self._worker is not None:
            self._worker.stop()
            self._worker = None
        ended = self.wait(timeout)
        if self._abandoned is not None:
            self._abandoned.join(timeout)
            self._abandoned = None
        self._round = None
        return ended

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict[str, Any]:
        """Round counter and an uncollected result, as plain data (call after :meth:`wait`)."""
        if self.busy:
            raise RuntimeError("cannot capture the trainer state while a round is running")
        pending = None
        rnd = self._round
        if rnd is not None:
            if rnd.worker_failed:  # what collect() would swap in: the round computed here
                rnd.result = self._run(rnd, rnd.net.copy(), rnd.optimizer.copy(), here=True)
                rnd.worker_failed = False
            r = rnd.result
            pending = {"index": r.index, "started_at": r.started_at, "points": r.points,
                       "loss": r.loss, "error": r.error, "warning": r.warning,
                       "net": None if r.net is None else r.net.state_arrays(),
                       "optimizer": None if r.optimizer is None else r.optimizer.state_arrays()}
        return {"rounds_started": self.rounds_started, "pending": pending}

    @staticmethod
    def state_schema(net: Schema, optimizer: Schema) -> Schema:
        """What :meth:`set_state` accepts (:mod:`fmu_common.state_schema`), with ``net`` and
        ``optimizer`` the schemas of the learner's network and optimizer arrays."""
        pending = record({"index": integer(0), "started_at": finite, "points": integer(0),
                          "loss": real, "error": optional(text), "warning": optional(text),
                          "net": optional(net), "optimizer": optional(optimizer)})
        return record({"rounds_started": integer(0), "pending": optional(pending)})

    def set_state(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`get_state`."""
        if self.busy:
            raise RuntimeError("cannot restore the trainer state while a round is running")
        p = state["pending"]
        rnd = None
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
            rnd = _Round(result.index, result.started_at, self.config, net, optimizer,
                         np.zeros((0, 2)), np.zeros(0), result=result)
            rnd.done.set()
        self.rounds_started = int(state["rounds_started"])
        self._round = rnd

    # ------------------------------------------------------------------ rounds
    def _run(self, rnd: _Round, net: FeatureNetwork, optimizer: Adam, here: bool = False,
             stop: threading.Event | None = None) -> RoundResult:
        """Round ``rnd`` trained into ``net``/``optimizer``: on this thread (``here``, or the
        sync trainer) or as the trainer's background runs it (worker or thread)."""
        x, y = rnd.x, rnd.y
        try:
            if here or not self.asynchronous:
                loss, warning = self._train_here(rnd, net, optimizer, stop), None
            else:
                loss, warning = self._train(rnd, net, optimizer)
            error = None
            if not np.isfinite(loss):
                error = "non-finite loss"
            elif not net.all_finite():
                error = "non-finite network parameters"
        except _RoundFailed as exc:
            return RoundResult(rnd.index, rnd.started_at, len(y), None, None, float("nan"),
                               str(exc))
        except Exception as exc:  # reported as a rejected round, never raised into the step
            return RoundResult(rnd.index, rnd.started_at, len(y), None, None, float("nan"),
                               f"training raised {type(exc).__name__}: {exc}")
        return RoundResult(rnd.index, rnd.started_at, len(x), net, optimizer, loss, error, warning)

    def _train(self, rnd: _Round, net: FeatureNetwork,
               optimizer: Adam) -> tuple[float, str | None]:
        """:func:`train_round` in the worker process, or on this (background) thread without
        one (``net``/``optimizer`` are updated); returns the loss and a warning if the round
        had to leave the worker."""
        if self.worker_executable is None:
            return self._train_here(rnd, net, optimizer, self._stop), None
        try:
            if self._worker is None:  # the previous one ended during a round
                self._worker = training_worker.WorkerProcess(self.worker_executable)
                if self._stop.is_set():
                    raise training_worker.WorkerError("training stopped")
            reply = self._worker.train(training_worker.Request(
                rnd.config.as_dict(), rnd.index, net.theta, optimizer.state_arrays(), rnd.x,
                rnd.y))
        except training_worker.WorkerError as exc:
            never_worked = (self._worker is not None and self._worker.served == 0
                            and not exc.killed)
            self._worker = None  # a new one is started for the next round
            if self._stop.is_set():
                raise _RoundFailed(str(exc)) from None
            if not never_worked:
                rnd.worker_failed = True  # collect() computes the round on its thread
                raise _RoundFailed(str(exc)) from None
            # A worker that never answered will not start to: train on this thread from now
            # on, this round too, so nothing is lost.
            self.worker_executable, self._worker_problem = None, str(exc)
            return self._train_here(rnd, net, optimizer, self._stop), (
                f"the training worker process failed before its first round ({exc}); "
                f"training rounds run on a background thread from now on")
        if reply.error is not None or reply.theta is None or reply.optimizer is None:
            raise _RoundFailed(f"training raised {reply.error}")
        net.theta[...] = reply.theta
        optimizer.load_state_arrays(reply.optimizer)
        return reply.loss, None

    @staticmethod
    def _train_here(rnd: _Round, net: FeatureNetwork, optimizer: Adam,
                    stop: threading.Event | None) -> float:
        return train_round(net, optimizer, rnd.x, rnd.y, rnd.config,
                           training_rng(rnd.config.seed, rnd.index), stop)

    def _background(self, rnd: _Round, abandoned: threading.Thread | None) -> None:
        try:
            if abandoned is not None:  # the worker first answers the round nobody needs
                abandoned.join()
            rnd.result = self._run(rnd, rnd.net.copy(), rnd.optimizer.copy())
        finally:
            rnd.done.set()
            self._leave_switching()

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


class _RoundFailed(Exception):
    """A round that did not produce a network; the message says why."""
