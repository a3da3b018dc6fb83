"""Instantiating and freeing an FMU over and over leaves memory and ``sys.path`` flat."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("instantiate_cycles",
                                               ROOT / "benchmarks" / "instantiate_cycles.py")
instantiate_cycles = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(instantiate_cycles)

ROLES = ("plant", "controller", "command")


def _fmu(fmus, fmus3, role: str, version: int) -> Path:
    return (fmus if version == 2 else fmus3)[role]


@pytest.mark.parametrize("version", [2, 3])
def test_a_short_run_of_cycles_keeps_objects_and_sys_path_flat(fmus, fmus3, version):
    r = instantiate_cycles.measure(_fmu(fmus, fmus3, "plant", version), 40)
    assert r["sys_path_after"] == r["sys_path_before"]
    # pythonfmu 0.7.0 leaks one list per fmi2Instantiate (see fmu_common.fmi2_adapter).
    assert r["objects_per_cycle"] <= (1 if version == 2 else 0), r


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("role", ROLES)
def test_a_thousand_cycles_grow_memory_by_less_than_a_kib_each(fmus, fmus3, role, version):
    r = instantiate_cycles.measure(_fmu(fmus, fmus3, role, version), 1000)
    assert r["sys_path_after"] == r["sys_path_before"]
    assert r["bytes_per_cycle"] < 1024, r
    assert r["objects_per_cycle"] <= 1, r
