"""Shared fixtures: the project's FMUs, built once per test session."""
from __future__ import annotations

from pathlib import Path

import pytest

from cosim.build import build_all


@pytest.fixture(scope="session")
def fmus(tmp_path_factory) -> dict[str, Path]:
    """``{"plant": path, "controller": path}`` of freshly built FMUs."""
    return build_all(tmp_path_factory.mktemp("fmus"))
