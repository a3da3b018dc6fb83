"""The closed loop stepped in-process, without FMI: the yardstick for what FMI costs.

Uses the same controller core and plant model as the FMUs and the same
Gauss-Seidel data flow as the master: at ``t_k`` the controller sees
``x(t_k)``, ``r(t_k)`` and the actuator's output ``a(t_k)`` (the plant's
``delta_a_applied``), the plant integrates ``[t_k, t_k + h]`` with ``u_k``
held and passed through the plant's actuator model
(:class:`fmu_common.actuator.Actuator`, none by default).  Columns are named like the master's (``plant.phi``,
``controller.delta_a``, ...), so results of both paths compare directly.

It computes with one BLAS thread, as the FMU does (:mod:`fmu_controller.blas_threads`):
OpenBLAS rounds a float32 product differently with two threads, and a busy machine makes
its threads many times slower.

A step the controller refuses (:meth:`~fmu_controller.controller.AdaptiveController.advance`
returns a message; the FMU returns ``Discard`` with it) stops the run with
:class:`StepRefused`, which carries the message and the rows computed so far.
"""
from __future__ import annotations

import time
from typing import Any, Callable, Mapping

import numpy as np

from fmu_common.actuator import Actuator, ActuatorState
from fmu_common.scenarios import Scenario
from fmu_controller import blas_threads
from fmu_controller.config import ControllerConfig
from fmu_controller.controller import AdaptiveController, build_controller
from fmu_plant import wing_rock

COLUMNS = ("time", "command.r", "controller.delta_a", "controller.u_ad", "controller.u_ad_mean",
           "controller.u_ad_std",
           "controller.phi_m", "controller.p_m", "controller.e_phi", "controller.e_p",
           "controller.W_norm", "plant.phi", "plant.p", "plant.Delta", "controller.delta_a_cmd",
           "controller.hedge", "plant.delta_a_applied")


class StepRefused(RuntimeError):
    """The controller refused a step; ``data`` holds the rows up to the refused step's start."""

    def __init__(self, message: str, data: np.ndarray) -> None:
        super().__init__(message)
        self.data = data


def run_inprocess(scenario: Scenario, step_size: float, controller: Mapping[str, Any] | None = None,
                  plant_weights: tuple[float, ...] = wing_rock.PAPER_WEIGHTS,
                  max_step: float = wing_rock.DEFAULT_MAX_STEP,
                  stop_time: float | None = None,
                  probe: Callable[[AdaptiveController, np.ndarray], Any] | None = None,
                  actuator: Actuator | None = None,
                  ) -> tuple[np.ndarray, dict[str, Any]]:
    """Simulate ``scenario`` and return ``(data, info)``; ``data`` is a structured array.

    ``actuator`` is the plant's actuator (the plant FMU's ``delta_a_limit``,
    ``delta_a_rate_limit``, ``delta_a_delay``); ``None``: the command is applied as it is.

    ``probe(core, data)``, if given, is called with the controller at the end of
    the run (before it is closed) and the recorded data; its result is ``info["probe"]``.
    Raises :class:`StepRefused` if the controller refuses a step.
    """
    config = ControllerConfig.from_values(dict(controller or {}))
    core = build_controller(config)
    stop = scenario.stop_time if stop_time is None else stop_time
    n = round(stop / step_size)
    out = np.empty((n + 1, len(COLUMNS)))
    W = tuple(plant_weights)
    phi, p = scenario.x0
    plant_actuator = actuator or Actuator()
    applied = ActuatorState()
    controller_s, plant_s = np.zeros(n), np.zeros(n)  # wall time of each step [s]
    trained = np.zeros(n, dtype=bool)  # a training round finished in this step
    clock = time.perf_counter
    started = clock()
    blas_threads.enter()  # one BLAS thread, as in the FMU: the same numbers, whatever the host set
    try:
        for k in range(n + 1):
            t = k * step_size
            r = scenario.command(t)
            t0 = clock()
            a = applied.position
            ev = core.evaluate(phi, p, r, a)
            t1 = clock()
            out[k] = (t, r, ev.delta_a, ev.u_ad, ev.u_ad_mean, ev.u_ad_std, ev.x_m[0], ev.x_m[1], ev.e[0], ev.e[1],
                      core.W_norm, phi, p, wing_rock.uncertainty(W, phi, p), ev.delta_a_cmd, ev.hedge, a)
            if k == n:
                break
            count = core.learner_stats()["train_count"]
            t2 = clock()
            problem = core.advance(phi, p, r, step_size, a)
            t3 = clock()
            if problem is not None:
                raise StepRefused(f"the controller refused the step at t = {t:g} s: {problem}",
                                  _table(out[:k + 1]))
            segments, applied = plant_actuator.step(applied, t, step_size, ev.delta_a)
            for duration, u, slope in segments:
                phi, p = wing_rock.integrate(W, phi, p, u, duration, max_step, slope)
            plant_s[k] = clock() - t3
            controller_s[k] = (t1 - t0) + (t3 - t2)
            trained[k] = core.learner_stats()["train_count"] > count
        probed = probe(core, _table(out)) if probe is not None else None
    finally:
        blas_threads.leave()
        core.close()
    info = {"wall_time_s": clock() - started, "W": core.W.copy(), **core.learner_stats(),
            "timings": {"controller": controller_s, "plant": plant_s, "trained": trained},
            "probe": probed}
    return _table(out), info


def visited_model_error(core: AdaptiveController, data: np.ndarray, every: int = 10) -> float:
    """RMS over every ``every``-th recorded state ``x_k`` of ``core``'s current mean estimate
    minus the true ``Delta(x_k)`` [rad/s^2]: how well the model (at the end of a run, as a
    ``probe`` of :func:`run_inprocess`) knows the whole visited region."""
    rows = data[::every]
    states = np.column_stack([rows["plant.phi"], rows["plant.p"]])
    return float(np.sqrt(np.mean((core.mean_estimate(states) - rows["plant.Delta"]) ** 2)))


def _table(rows: np.ndarray) -> np.ndarray:
    """``rows`` as a structured array with :data:`COLUMNS`."""
    data = np.zeros(len(rows), dtype=[(c, "f8") for c in COLUMNS])
    for i, c in enumerate(COLUMNS):
        data[c] = rows[:, i]
    return data
