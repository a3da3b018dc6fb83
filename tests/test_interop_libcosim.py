"""libcosim (DNV's Open Simulation Platform) via libcosimpy runs the loop, from SSP and through its API.

libcosim's fixed-step algorithm is Jacobi with a value exchange during
initialisation: it matches :func:`tests.interop.jacobi_reference`.  Its
clock counts integer nanoseconds and hands each FMU the step
``t_{k+1} - t_k`` converted to seconds, which differs from 0.05 by an ulp
now and then (0.04999999999999999, 0.05000000000000002): that is the
~1e-14 difference to the reference.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from libcosimpy._internal import get_last_error_message
from libcosimpy.CosimEnums import CosimVariableType
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimSlave import CosimLocalSlave

from cosim.ssp import export_ssp
from cosim.system import closed_loop
from fmu_controller.config import ControllerConfig
from fmu_controller.controller import build_controller
from tests.interop import (H, LINKS, N_STEPS, SCENARIO, START_VALUES, TOLERANCE, jacobi_reference,
                           master_trajectory, max_differences, record)

pytestmark = pytest.mark.slow  # third-party tool

log_output_level(CosimLogLevel.WARNING)  # the default level prints ~60 debug lines per FMU


def _variables(ex: CosimExecution, index: int) -> dict[str, int]:
    return {v.name.decode(): v.reference for v in ex.slave_variables(index)}


def _run(ex: CosimExecution, n_steps: int, extra: tuple[tuple[str, str], ...] = ()) -> dict[str, np.ndarray]:
    """Step ``n_steps`` times; rows ``1..n`` of ``(phi, p, u)`` plus the ``extra`` (role, variable) columns.

    After step k the plant's outputs are ``x_k`` and the controller's output
    ``delta_a`` is ``u_k`` (the value handed to the plant for the next step).
    """
    idx = {role: ex.slave_index_from_instance_name(role) for role in ("command", "controller", "plant")}
    refs = {role: _variables(ex, i) for role, i in idx.items()}
    observer = CosimObserver.create_last_value()
    ex.add_observer(observer)
    integers = {v.name.decode() for v in ex.slave_variables(idx["controller"])
                if v.type == CosimVariableType.INTEGER.value}
    columns = (("plant", "phi"), ("plant", "p"), ("controller", "delta_a"), *extra)
    readers = [(observer.last_integer_values if role == "controller" and var in integers
                else observer.last_real_values, idx[role], [refs[role][var]]) for role, var in columns]
    rows = np.empty((n_steps, len(columns)))
    for k in range(n_steps):
        assert ex.step(1), get_last_error_message()
        rows[k] = [read(i, ref)[0] for read, i, ref in readers]
    return {"xu": rows[:, :3], **{f"{r}.{v}": rows[:, 3 + i] for i, (r, v) in enumerate(extra)}}


def test_libcosim_runs_the_exported_ssp_like_the_jacobi_reference(interop_ssp, interop_master):
    ex = CosimExecution.from_ssp_file(ssp_path=str(interop_ssp))  # step size from the OSP annotation
    got = _run(ex, N_STEPS)["xu"]
    diff = max_differences(got, jacobi_reference()[1:])
    record("libcosim (SSP)", **diff, vs_our_jacobi_master=max_differences(
        got, master_trajectory(interop_master["jacobi"])[1:]))
    assert max(diff.values()) < TOLERANCE


def test_libcosim_api_with_connections_and_integer_initial_values(fmus):
    """The choices mode and scenario are Integer codes (libcosim 0.11 lists no Enumeration)."""
    ex = CosimExecution.from_step_size(step_size=round(H * 1e9))  # nanoseconds
    idx = {role: ex.add_local_slave(CosimLocalSlave(fmu_path=str(fmus[role]), instance_name=role))
           for role in ("command", "controller", "plant")}
    refs = {role: _variables(ex, i) for role, i in idx.items()}
    for src, out, dst, inp in LINKS:
        assert ex.connect_real_variables(idx[src], refs[src][out], idx[dst], refs[dst][inp]) == 0
    for role, values in START_VALUES.items():
        for var, value in values.items():
            setter = ex.integer_initial_value if isinstance(value, int) else ex.real_initial_value
            assert setter(idx[role], refs[role][var], value), f"{role}.{var}"
    got = _run(ex, N_STEPS)["xu"]
    diff = max_differences(got, jacobi_reference()[1:])
    record("libcosim (API)", **diff)
    assert max(diff.values()) < TOLERANCE


def test_libcosim_smoke_run_of_sdmrac(fmus, tmp_path):
    """The Bayesian deep controller (torch inside the FMU) in libcosim's worker threads."""
    params = {"mode": "sdmrac", "train_interval": 5.0}
    try:
        build_controller(ControllerConfig.from_values(params)).close()
    except Exception as exc:  # noqa: BLE001 - any failure means the mode is not usable yet
        pytest.skip(f"mode sdmrac does not initialise in this tree: {type(exc).__name__}: {exc}")
    stop = 20.0
    ssp = export_ssp(tmp_path / "sdmrac.ssp", "sdmrac", SCENARIO, {"train_interval": 5.0}, {}, fmus, H,
                     stop_time=stop)
    ex = CosimExecution.from_ssp_file(ssp_path=str(ssp))
    extra = (("controller", "u_ad_std"), ("controller", "train_count"), ("controller", "e_phi"))
    out = _run(ex, round(stop / H), extra)
    assert np.all(np.isfinite(out["xu"]))
    assert out["controller.train_count"][-1] >= 3  # trained at 5, 10 and 15 s
    assert out["controller.u_ad_std"][-1] > 0.0  # the spread of the feature draws
    assert np.abs(out["controller.e_phi"]).max() < 0.5


@pytest.mark.parametrize("mode", ["mrac", "sdmrac"])
def test_libcosim_runs_the_exported_archive_as_sdmrac_run_jacobi(fmus, tmp_path, mode):
    """20 s at h = 0.01 s: ``plant.phi`` within 1e-9 of ``sdmrac run --mode MODE --step 0.01
    --algorithm jacobi`` (the same call), with the mode applied from the archive's Integer binding."""
    h, stop = 0.01, 20.0
    ssp = export_ssp(tmp_path / f"{mode}.ssp", mode, SCENARIO, {}, {}, fmus, h, stop_time=stop)
    got = _run(CosimExecution.from_ssp_file(ssp_path=str(ssp)), round(stop / h))["xu"][:, 0]
    ours = closed_loop(fmus, SCENARIO, {"mode": mode}, algorithm="jacobi").run(stop, h)
    deviation = float(np.max(np.abs(got - ours["plant.phi"][1:])))
    record(f"libcosim (SSP, {mode}, h = 0.01) vs sdmrac run --algorithm jacobi", phi=deviation)
    assert deviation <= 1e-9
    default = closed_loop(fmus, SCENARIO, {"mode": "sdmrac" if mode == "mrac" else "mrac"},
                          algorithm="jacobi").run(stop, h)
    assert np.max(np.abs(got - default["plant.phi"][1:])) > 1e-6  # the other mode differs


@pytest.mark.xfail(strict=True, reason="libcosim 0.11 (libcosimpy 0.0.6) supports FMI 1.0 and 2.0 only: "
                   "cosim_local_slave_create returns NULL with 'Unsupported FMI version' for an FMI 3.0 "
                   "FMU (and adding that NULL slave segfaults)")
def test_libcosim_loads_an_fmi3_fmu(fmi3_container):
    slave = CosimLocalSlave(fmu_path=str(fmi3_container), instance_name="loop")
    assert slave.ptr(), get_last_error_message()  # never add a NULL slave: it crashes the process
    ex = CosimExecution.from_step_size(step_size=round(H * 1e9))
    assert ex.add_local_slave(slave) == 0
    assert math.isfinite(ex.step(1))
