"""The asynchronous trainer's worker: training rounds in a separate Python process.

Why a process: the control step and the master are Python, and so is the
glue between the numpy operations of a training round.  On a thread the two
contend for the interpreter lock, which slows the stepping thread while a
round runs (figures in docs/performance.md); in its own process a round runs on the second core
untouched, and the thread that waits for it sleeps in a pipe read.  The worker
runs on spare CPU time only (:func:`lower_priority`).

Protocol (:class:`WorkerProcess`): the parent writes one pickled
:class:`Request` to the worker's stdin and reads one pickled reply (a
:class:`Reply`) from its stdout, per round.  Pickle is safe here because
both ends are this module, connected by private pipes.  The worker computes
exactly :func:`~fmu_controller.training_round.train_round` on the inputs it is
given, so a round's result does not depend on where it ran.

The worker's interpreter is the host's own Python (``sys.executable``, or
the interpreter a virtual environment was created from).  A host that embeds
Python without a ``python`` executable gets ``None`` from
:func:`python_executable`, and the trainer runs its rounds on a thread
instead.
"""
from __future__ import annotations

import os
import pickle
import subprocess
import sys
import tempfile
import weakref
from dataclasses import dataclass
from typing import Any, BinaryIO


def lower_priority() -> str:
    """Run this process on spare CPU time only: ``SCHED_IDLE`` on Linux, else ``nice 19``;
    returns which one (``"none"`` if neither could be set).

    A round that the worker has not finished by its swap-in is computed by the step itself
    (:mod:`fmu_controller.training_schedule`), so the worker need not compete for the CPU;
    at the host's priority it did, and on a busy machine the steps then lost more time
    than the training saved (measured: docs/performance.md, "The asynchronous trainer").
    On a machine with a free core the worker runs as fast at any priority.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        return "SCHED_IDLE"
    except (AttributeError, OSError):
        pass
    try:
        os.nice(19)
        return "nice 19"
    except (AttributeError, OSError):
        return "none"


if __name__ == "__main__":  # the worker process: before anything else, as importing numpy
    lower_priority()  # takes 0.2 s of CPU time

import numpy as np  # noqa: E402

from .config import ControllerConfig  # noqa: E402
from .network import Architecture, FeatureNetwork  # noqa: E402
from .training_round import Adam, train_round, training_rng  # noqa: E402


@dataclass
class Request:
    """One training round: everything :func:`~fmu_controller.training_round.train_round` needs."""

    config: dict[str, Any]
    index: int  # round number, selects the random stream
    theta: np.ndarray  # network parameters, in the network's dtype
    optimizer: dict[str, Any]  # Adam.state_arrays()
    x: np.ndarray
    y: np.ndarray


@dataclass
class Reply:
    loss: float
    theta: np.ndarray | None  # trained parameters (None if the round raised)
    optimizer: dict[str, Any] | None
    error: str | None  # "ExceptionType: message" if the round raised


def run_request(request: Request) -> Reply:
    """Train as the parent would have (the worker's side of the protocol)."""
    try:
        config = ControllerConfig.from_values(request.config)
        net = FeatureNetwork(Architecture.from_config(config), config.prior_sigma,
                             theta=request.theta, dtype=request.theta.dtype)
        optimizer = Adam(net.size, config.learning_rate, net.dtype)
        optimizer.load_state_arrays(request.optimizer)
        loss = train_round(net, optimizer, request.x, request.y, config,
                           training_rng(config.seed, request.index))
        return Reply(loss, net.theta, optimizer.state_arrays(), None)
    except Exception as exc:  # reported to the parent as a rejected round
        return Reply(float("nan"), None, None, f"{type(exc).__name__}: {exc}")


def serve(requests: BinaryIO, replies: BinaryIO) -> None:
    """Answer requests until the parent closes the pipe."""
    while True:
        try:
            request = pickle.load(requests)
        except EOFError:
            return
        pickle.dump(run_request(request), replies, protocol=pickle.HIGHEST_PROTOCOL)
        replies.flush()


def python_executable() -> str | None:
    """A Python interpreter of this environment to run the worker, or ``None``.

    ``sys.executable`` is the host program itself when Python is embedded
    (it is then not called ``python...``); a virtual environment's
    interpreter is preferred, since it sees the same packages.
    """
    for candidate in (sys.executable, getattr(sys, "_base_executable", None)):
        if (candidate and os.path.basename(candidate).lower().startswith("python")
                and os.access(candidate, os.X_OK)):
            return candidate
    return None


class WorkerError(RuntimeError):
    """The worker process could not be started or ended during a round."""

    def __init__(self, message: str, killed: bool = False) -> None:
        super().__init__(message)
        self.killed = killed  # ended by a signal (stopped), not by its own failure


class WorkerProcess:
    """One worker process, started on construction, reused for every round.

    Its standard error goes to a temporary file, whose last line names the
    cause when the worker ends unexpectedly (e.g. an interpreter without numpy).
    """

    def __init__(self, executable: str) -> None:
        package_root = _import_root()
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            p for p in (package_root, env.get("PYTHONPATH", "")) if p)
        env["OPENBLAS_NUM_THREADS"] = env["OMP_NUM_THREADS"] = "1"  # one core for training
        #: Rounds answered so far (0: the worker has not been seen working).
        self.served = 0
        self._stderr = tempfile.TemporaryFile()
        try:
            self._process = subprocess.Popen(
                [executable, "-m", "fmu_controller.training_worker"], stdin=subprocess.PIPE,
                stdout=subprocess.PIPE, stderr=self._stderr, env=env)
        except OSError as exc:
            self._stderr.close()
            raise WorkerError(f"could not start the training process {executable!r}: {exc}") from exc
        # Ended with its owner, also when the owner is dropped without stop().
        weakref.finalize(self, _kill, self._process, self._stderr)

    def train(self, request: Request) -> Reply:
        """Run one round in the worker; ``WorkerError`` if it is not running or dies."""
        process = self._process
        try:
            pickle.dump(request, process.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            process.stdin.flush()
            reply = pickle.load(process.stdout)
        except (OSError, EOFError, pickle.UnpicklingError) as exc:
            try:
                code = process.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                code = None
            if code is not None and code < 0:
                raise WorkerError("the training process was stopped", killed=True) from None
            raise WorkerError(f"the training process ended (exit code {code}, "
                              f"{type(exc).__name__}): {self._last_error_line()}") from None
        self.served += 1
        return reply

    def stop(self) -> None:
        """Kill the worker (a round in flight ends with ``WorkerError`` in :meth:`train`)."""
        _kill(self._process, self._stderr)

    def _last_error_line(self) -> str:
        try:
            self._stderr.seek(0)
            lines = [ln.strip() for ln in self._stderr.read().decode(errors="replace").splitlines()]
        except (OSError, ValueError):
            return "no message"
        lines = [ln for ln in lines if ln]
        return lines[-1][-300:] if lines else "no message"


def _import_root() -> str:
    """The folder that this module's top-level package is imported from: the source tree, or an
    FMU's extracted ``resources`` (its code sits in a private package there, see
    :mod:`fmu_common.provenance`; the first of its extractions that still exists)."""
    top = sys.modules[__name__.partition(".")[0]]
    folders = [p for p in top.__path__ if os.path.isdir(p)] or list(top.__path__)
    return os.path.dirname(os.path.abspath(folders[0]))


def _kill(process: subprocess.Popen, stderr: Any) -> None:
    if process.poll() is None:
        process.kill()
    process.wait()
    for pipe in (process.stdin, process.stdout, stderr):
        try:
            pipe.close()
        except (OSError, ValueError):
            pass


def main() -> None:
    requests = sys.stdin.buffer
    replies = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())  # stray prints cannot corrupt the replies
    serve(requests, replies)


if __name__ == "__main__":
    # Through the package, so that pickled replies name fmu_controller.training_worker, not __main__.
    from fmu_controller import training_worker

    training_worker.main()
