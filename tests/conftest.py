"""Shared fixtures. Tests use real FMUs, built (only if stale) once per session.

``pytest --port DEVICE`` (a pyserial URL such as /dev/ttyACM0) runs the tests marked
``hardware`` (they only need a board speaking hil/PROTOCOL.md) against that board; without
it they run against ``testbench emulate --pty``. Tests that inject faults or compare with
the simulated plant always use the emulator. ``pytest --port DEVICE -m hardware`` runs only
the board's tests. They command zero torque, or briefly the configured torque limit (the
limits test): run them with the leg clamped or the motor uncoupled.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--port", default=None, metavar="DEVICE",
                     help="run the hardware-capable HIL tests against the drive/encoder board "
                          "at this pyserial URL instead of the emulator's pty")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "slow: a long sweep or synthesis (a minute or more on a "
                            "loaded 2-core machine); `make test` runs it, `-m 'not slow'` "
                            "deselects it")
    config.addinivalue_line("markers", "hardware: runs against the board given by --port "
                            "(the emulator's pty without it)")


# tests of a minute or more at load 10-30 that use no module-scoped fixture (the 80 slowest of
# `pytest -n 2 --durations=80`, 2026-12-21): started right after the `slow` ones
LONG_FIRST = ("tests/test_mu_synthesis.py::test_synth_designs_for_a_changed_leg",
              "tests/test_leg_derivation.py::test_generated_python_is_fresh_and_matches_sympy",
              "tests/test_sweeps.py::test_montecarlo_samples_equal_testbench_run_of_each_sample")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The ``slow`` tests first, then LONG_FIRST (a stable sort: every other test keeps its
    place). With ``make test``'s two workers and work stealing, the other worker runs the
    rest meanwhile, instead of a synthesis starting late and running alone at the end. A
    test moved here must use no module-scoped fixture: away from its module, it would set
    that fixture up a second time."""
    def rank(item: pytest.Item) -> int:
        return 0 if item.get_closest_marker("slow") else 1 if item.nodeid in LONG_FIRST else 2

    items.sort(key=rank)


@pytest.fixture(scope="session")
def fmu_path() -> Callable[[str], Path]:
    """fmu_path("Leg") -> build/fmus/Leg.fmu, rebuilt first if any of its sources changed."""
    from plant_models.build import ensure_built

    built = ensure_built()
    return built.__getitem__


@pytest.fixture(scope="session")
def board_port(request: pytest.FixtureRequest) -> str | None:
    """The --port URL, or None: use the emulator."""
    return request.config.getoption("--port")
