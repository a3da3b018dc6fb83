"""The closed loop stepped in-process, without FMI: the yardstick for what FMI costs.

Uses the same controller core and plant model as the FMUs and the same
Gauss-Seidel data flow as the master: at ``t_k`` the controller sees
``x(t_k)`` and ``r(t_k)``, the plant integrates ``[t_k, t_k + h]`` with
``u_k`` held.  Columns are named like the master's (``plant.phi``,
``controller.delta_a``, ...), so results of both paths compare directly.
"""
from __future__ import annotations

import time
from typing import Any, Mapping

import numpy as np

from fmu_common.scenarios import Scenario
from fmu_controller.config import ControllerConfig
from fmu_controller.controller import build_controller
from fmu_plant import wing_rock

COLUMNS = ("time", "command.r", "controller.delta_a", "controller.u_ad", "controller.u_ad_std",
           "controller.phi_m", "controller.p_m", "controller.e_phi", "controller.e_p",
           "controller.W_norm", "plant.phi", "plant.p", "plant.Delta")


def run_inprocess(scenario: Scenario, step_size: float, controller: Mapping[str, Any] | None = None,
                  plant_weights: tuple[float, ...] = wing_rock.PAPER_WEIGHTS,
                  max_step: float = wing_rock.DEFAULT_MAX_STEP,
                  stop_time: float | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """Simulate ``scenario`` and return ``(data, info)``; ``data`` is a structured array."""
    config = ControllerConfig.from_values(dict(controller or {}))
    core = build_controller(config)
    stop = scenario.stop_time if stop_time is None else stop_time
    n = round(stop / step_size)
    out = np.empty((n + 1, len(COLUMNS)))
    W = tuple(plant_weights)
    phi, p = scenario.x0
    started = time.perf_counter()
    try:
        for k in range(n + 1):
            t = k * step_size
            r = scenario.command(t)
            ev = core.evaluate(phi, p, r)
            out[k] = (t, r, ev.delta_a, ev.u_ad, ev.u_ad_std, ev.x_m[0], ev.x_m[1], ev.e[0], ev.e[1],
                      core.W_norm, phi, p, wing_rock.uncertainty(W, phi, p))
            if k == n:
                break
            core.advance(phi, p, r, step_size)
            phi, p = wing_rock.integrate(W, phi, p, ev.delta_a, step_size, max_step)
    finally:
        core.close()
    info = {"wall_time_s": time.perf_counter() - started, "W": core.W.copy(),
            **core.learner_stats()}
    data = np.zeros(n + 1, dtype=[(c, "f8") for c in COLUMNS])
    for i, c in enumerate(COLUMNS):
        data[c] = out[:, i]
    return data, info
