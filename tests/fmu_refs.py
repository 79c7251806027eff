"""Helpers for the tests on third-party FMUs (tests/test_fmu_*.py).

The Modelica Reference FMUs live in ``../shared/fmus/{fmi2,fmi3}`` relative to the project
root (README there); ``TESTBENCH_REFERENCE_FMUS`` names another folder (a git worktree sits
elsewhere). A test that needs them skips with the reason when the folder is absent.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from testbench.algorithm import Algorithm
from testbench.component import Component
from testbench.observer import Recorder, RunInfo
from testbench.runner import RunResult, run
from testbench.system import System

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = Path(os.environ.get("TESTBENCH_REFERENCE_FMUS", ROOT.parent / "shared" / "fmus"))
MODELS = {2: ("BouncingBall", "Dahlquist", "Feedthrough", "Stair", "VanDerPol"),
          3: ("BouncingBall", "Dahlquist", "Feedthrough", "Stair", "StateSpace", "VanDerPol")}


def ref_fmu(version: int, model: str) -> Path:
    """The Reference FMU, or skip the test saying where it was looked for."""
    p = REFERENCE / f"fmi{version}" / f"{model}.fmu"
    if not p.is_file():
        pytest.skip(f"the Modelica Reference FMUs are absent ({p} not found; they live in "
                    "../shared/fmus, or set TESTBENCH_REFERENCE_FMUS)")
    return p


def run_system(components: Sequence[Component], connections: Sequence[str], dt_ns: int,
               n: int, externals: Sequence[str] = (), table: np.ndarray | None = None
               ) -> RunResult:
    """Run components through the one run loop; ``table[k]`` drives ``externals`` at t_k."""
    system = System(components, connections, externals)
    return run(Algorithm(system, dt_ns), n, RunInfo("<test>", dt_ns, n * dt_ns), (), table)


def recorded(res: RunResult, signal: str) -> np.ndarray:
    rec: Recorder = res.recorder
    assert res.outcome == "passed", res.fault
    return rec[signal]
