"""Shared fixtures. Tests use real FMUs, built (only if stale) once per session."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def fmu_path() -> Callable[[str], Path]:
    """fmu_path("Leg") -> build/fmus/Leg.fmu, rebuilt first if any of its sources changed."""
    from plant_models.build import ensure_built

    built = ensure_built()
    return built.__getitem__
