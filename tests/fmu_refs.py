"""Helpers for the tests on third-party FMUs (tests/test_fmu_*.py).

The Modelica Reference FMUs live in ``../shared/fmus/{fmi2,fmi3}`` relative to the project
root (README there); from a git worktree, beside its main checkout; ``TESTBENCH_REFERENCE_FMUS``
names another folder. A test that needs them skips with the reason when the folder is absent.
"""

from __future__ import annotations

import os
import subprocess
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


def _reference() -> Path:
    """TESTBENCH_REFERENCE_FMUS, else ../shared/fmus beside the project, else beside the main
    checkout of the git worktree the project is in."""
    if "TESTBENCH_REFERENCE_FMUS" in os.environ:
        return Path(os.environ["TESTBENCH_REFERENCE_FMUS"])
    here = ROOT.parent / "shared" / "fmus"
    if here.is_dir():
        return here
    try:
        common = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--git-common-dir"],
                                capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return here
    return (ROOT / common).resolve().parent.parent / "shared" / "fmus" if common else here


REFERENCE = _reference()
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
