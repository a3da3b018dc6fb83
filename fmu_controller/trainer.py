"""Training rounds of the feature network, synchronous or on a background thread.

One round fits the network to a snapshot of the buffer ``{(x_i, y_i)}_{i=1..M}``
with ``train_steps`` Adam steps (learning rate ``learning_rate``), each on a
minibatch of ``batch_size`` indices drawn uniformly with replacement.  Loss
per step (``f`` is the network output for one draw of the features, ``s`` the
likelihood standard deviation ``noise_sigma`` [rad/s^2])::

    sdmrac:  L = mean_b (y_b - f(x_b))^2 / (2 s^2) + kl_weight KL(q || p) / M
    dmrac:   L = mean_b (y_b - f(x_b))^2 + l2_weight ||theta||^2

The ``sdmrac`` loss is the negative ELBO per data point (Blundell et al. 2015)
without the constant ``log(s sqrt(2 pi))`` of the Gaussian likelihood, so it is
never negative; ``theta`` in ``dmrac`` is every network parameter, head included.
The reported loss of a round is the mean of its step losses.

Every round trains a deep copy of the network and of its Adam state, so the
features in use never change under the controller's feet: the caller swaps
the result in (:class:`~fmu_controller.learner.DeepLearner`) or discards it.  A
round whose loss or parameters are not finite, or whose code raised, comes
back with ``error`` set.  The randomness of round ``n`` (minibatches and the
noise of the local reparameterisation) comes from a ``torch.Generator``
seeded from ``(seed, n)``, so a round's result depends only on its inputs,
whichever thread runs it and whenever.

``async`` runs the round on a daemon thread while stepping continues (with a
shorter interpreter switch interval, see :class:`_FastThreadSwitching`); at most
one round is in flight; :meth:`Trainer.poll` hands over the finished result.
Training uses one intra-op thread (:func:`single_thread`, restored after the
round): on the 2-core development machine, repeated 100-step rounds of the
default network took 0.12-9.6 s (dmrac) and up to 3.6 s (sdmrac) with torch's
default two threads, against a steady 0.12-0.15 s and 0.35-0.41 s with one.
"""
from __future__ import annotations

import contextlib
import copy
import sys
import threading
from dataclasses import dataclass
from typing import Any, Iterator

import numpy as np
import torch

from .config import ControllerConfig
from .network import Architecture, FeatureNetwork


@dataclass
class RoundResult:
    """Outcome of one training round."""

    index: int  # round number n, from 1
    started_at: float  # simulated time the round was started [s]
    points: int  # M, buffer points in the snapshot
    net: FeatureNetwork | None  # trained copy (None if the round failed)
    optimizer: torch.optim.Adam | None
    loss: float  # mean step loss (nan if failed before the first step)
    error: str | None = None  # why the round is rejected, None if accepted


def make_optimizer(net: FeatureNetwork, learning_rate: float) -> torch.optim.Adam:
    """Adam over all parameters (the fused CPU kernel: 10-20 % faster per step here)."""
    return torch.optim.Adam(net.parameters(), lr=learning_rate, fused=True)


def optimizer_arrays(optimizer: torch.optim.Adam) -> list[dict[str, np.ndarray]]:
    """Adam's per-parameter state (``step``, moments) as numpy copies, in parameter order.

    The hyper-parameters are not included: they come from the configuration.
    """
    state = optimizer.state_dict()["state"]
    n = len(optimizer.param_groups[0]["params"])
    return [{k: v.detach().numpy().copy() for k, v in state[i].items()} if i in state else {}
            for i in range(n)]


def load_optimizer_arrays(optimizer: torch.optim.Adam, arrays: list[dict[str, np.ndarray]]) -> None:
    """Inverse of :func:`optimizer_arrays` for an optimizer over the same parameters."""
    groups = optimizer.state_dict()["param_groups"]
    if len(arrays) != len(groups[0]["params"]):
        raise ValueError(f"optimizer state for {len(arrays)} parameters, the network has "
                         f"{len(groups[0]['params'])}")
    state = {i: {k: torch.from_numpy(np.array(v)) for k, v in entry.items()}
             for i, entry in enumerate(arrays) if entry}
    optimizer.load_state_dict({"state": state, "param_groups": groups})


def round_seed(seed: int, index: int) -> int:
    """Seed of the ``torch.Generator`` of round ``index`` (independent streams per round)."""
    state = np.random.SeedSequence([seed, 0x7472, index]).generate_state(2, np.uint32)
    return int(state[0]) << 31 | int(state[1]) >> 1


@contextlib.contextmanager
def single_thread() -> Iterator[None]:
    """Run torch with one intra-op thread in the calling thread, restoring the count after."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def train_round(net: FeatureNetwork, optimizer: torch.optim.Adam, x: np.ndarray, y: np.ndarray,
                config: ControllerConfig, generator: torch.Generator,
                stop: threading.Event | None = None) -> float:
    """Train ``net`` in place on ``(x, y)`` (see the module docstring); return the mean step loss.

    Returns early (with the mean so far) if ``stop`` is set, and ``nan`` as soon
    as a step loss is not finite.
    """
    xt = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float64))
    yt = torch.from_numpy(np.ascontiguousarray(y, dtype=np.float64))
    m = xt.shape[0]
    bayesian = net.arch.bayesian
    if bayesian:
        nll_scale = 0.5 / config.noise_sigma ** 2
        kl_scale = config.kl_weight / m
    total = 0.0
    steps = 0
    for _ in range(config.train_steps):
        if stop is not None and stop.is_set():
            break
        idx = torch.randint(m, (config.batch_size,), generator=generator)
        if bayesian:
            f, kl = net.forward_with_kl(xt[idx], generator)
            loss = nll_scale * (yt[idx] - f).square().mean() + kl_scale * kl
        else:
            f = net(xt[idx])
            loss = (yt[idx] - f).square().mean() + config.l2_weight * net.squared_norm()
        value = loss.item()
        if not np.isfinite(value):
            return float("nan")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        total += value
        steps += 1
    return total / steps if steps else float("nan")


#: CPython's thread switch interval while a background round runs [s] (the default is 5 ms).
ASYNC_SWITCH_INTERVAL = 1e-4


class _FastThreadSwitching:
    """Lowers the interpreter's thread switch interval while background rounds run.

    The stepping thread runs Python almost all the time, and the training
    thread needs the GIL for the Python between two torch operations (which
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

    @property
    def busy(self) -> bool:
        """A background round is running."""
        return self._thread is not None and self._thread.is_alive()

    @property
    def idle(self) -> bool:
        """No round is running and no result waits to be collected: :meth:`start` may be called."""
        return not self.busy and self._result is None

    def start(self, net: FeatureNetwork, optimizer: torch.optim.Adam, W: np.ndarray,
              x: np.ndarray, y: np.ndarray, t: float) -> RoundResult | None:
        """Start a round on copies of ``net``/``optimizer`` with the head set to ``W``.

        Synchronous: returns the result.  Asynchronous: returns ``None``; the
        result comes from :meth:`poll`.  Refuses (``RuntimeError``) while a round
        is in flight or its result has not been collected.
        """
        if not self.idle:
            raise RuntimeError("a training round is already in flight")
        self.rounds_started += 1
        net_copy, opt_copy = copy.deepcopy((net, optimizer))
        net_copy.set_head(W)
        args = (self.rounds_started, t, net_copy, opt_copy, x.copy(), y.copy())
        if not self.asynchronous:
            return self._run(*args)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run_into_slot, args=args,
                                        name="s-dmrac-trainer", daemon=True)
        _FastThreadSwitching.enter()
        try:
            self._thread.start()
        except BaseException:
            _FastThreadSwitching.leave()
            raise
        return None

    def poll(self) -> RoundResult | None:
        """The finished background round, once (``None`` while running or idle)."""
        if self._result is None or self.busy:
            return None
        result, self._result = self._result, None
        self._thread = None
        return result

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` seconds for the background round; True if none is running."""
        if self._thread is not None:
            self._thread.join(timeout)
        return not self.busy

    def close(self, timeout: float) -> bool:
        """Ask a running round to stop and wait up to ``timeout`` s; True if the thread ended."""
        self._stop.set()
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
                       "loss": r.loss, "error": r.error,
                       "net": None if r.net is None else r.net.state_arrays(),
                       "optimizer": None if r.optimizer is None else optimizer_arrays(r.optimizer)}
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
                                     torch.Generator())
                net.load_state_arrays(p["net"])
                optimizer = make_optimizer(net, self.config.learning_rate)
                load_optimizer_arrays(optimizer, p["optimizer"])
            result = RoundResult(int(p["index"]), float(p["started_at"]), int(p["points"]), net,
                                 optimizer, float(p["loss"]), p["error"])
        self.rounds_started = int(state["rounds_started"])
        self._result = result
        self._thread = None

    # ------------------------------------------------------------------ rounds
    def _run(self, index: int, t: float, net: FeatureNetwork, optimizer: torch.optim.Adam,
             x: np.ndarray, y: np.ndarray) -> RoundResult:
        try:
            generator = torch.Generator().manual_seed(round_seed(self.config.seed, index))
            with single_thread():
                loss = train_round(net, optimizer, x, y, self.config, generator, self._stop)
            error = None
            if not np.isfinite(loss):
                error = "non-finite loss"
            elif not net.all_finite():
                error = "non-finite network parameters"
        except Exception as exc:  # reported as a rejected round, never raised into the step
            return RoundResult(index, t, len(y), None, None, float("nan"),
                               f"training raised {type(exc).__name__}: {exc}")
        return RoundResult(index, t, len(y), net, optimizer, loss, error)

    def _run_into_slot(self, *args: Any) -> None:
        try:
            self._result = self._run(*args)
        finally:
            _FastThreadSwitching.leave()
