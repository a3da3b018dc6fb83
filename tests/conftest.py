"""Shared fixtures: the project's FMUs, built once per test session, and the interoperability loop."""
from __future__ import annotations

from pathlib import Path

import pytest

from cosim.build import build_all


@pytest.fixture(scope="session")
def fmus(tmp_path_factory) -> dict[str, Path]:
    """``{"plant": path, "controller": path, "command": path}`` of freshly built FMUs."""
    return build_all(tmp_path_factory.mktemp("fmus"))


@pytest.fixture(scope="session")
def fmus3(fmus) -> dict[str, Path]:
    """The FMI 3.0 variants by the same roles, built into the same folder (``<name>-fmi3.fmu``)."""
    return build_all(fmus["plant"].parent, fmi_version=3)


@pytest.fixture(scope="session")
def interop_ssp(fmus, tmp_path_factory) -> Path:
    """The interoperability loop (see ``tests/interop.py``) exported as an SSP archive."""
    from cosim.ssp import export_ssp
    from tests.interop import CONTROLLER, H, SCENARIO

    params = {k: v for k, v in CONTROLLER.items() if k != "mode"}
    return export_ssp(tmp_path_factory.mktemp("ssp") / "loop.ssp", CONTROLLER["mode"], SCENARIO,
                      params, {}, fmus, H)


@pytest.fixture(scope="session")
def interop_master(fmus) -> dict:
    """This project's master on the interoperability loop: ``{algorithm: Result}``."""
    from cosim.system import closed_loop
    from tests.interop import CONTROLLER, H, SCENARIO, STOP

    return {alg: closed_loop(fmus, SCENARIO, CONTROLLER, algorithm=alg, command_fmu=True).run(STOP, H)
            for alg in ("jacobi", "gauss-seidel")}


@pytest.fixture(scope="session")
def fmi3_container(fmus, tmp_path_factory) -> Path:
    """An FMI 3.0 FMU container of the loop (Jacobi), with every parameter exposed."""
    from tests.interop import build_container

    return build_container(fmus, tmp_path_factory.mktemp("fmi3"), ("controller", "plant", "command"),
                           fmi_version=3, expose_parameters=True)


def pytest_terminal_summary(terminalreporter):
    """The FMI Compliance Checker's verdict per FMU, when its tests ran."""
    from tests.native_hosts import CHECKER_SUMMARIES

    if CHECKER_SUMMARIES:
        terminalreporter.section("FMI Compliance Checker")
        for line in CHECKER_SUMMARIES:
            terminalreporter.line(line)
