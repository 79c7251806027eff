"""Sweep speed-ups change no result (issue 17 §3): the kept process pool, the FMU unzipped and
loaded once per process (testbench.fmu_archive.reuse_extractions), the μ controller built once
per file and period, the Poincaré sweep over processes.

Oracles: ``testbench run`` in a fresh process, which takes none of these shortcuts (a new
extraction, library load and controller build, no pool), for the Monte Carlo's samples (the μ
controller ignores plant parameters, so ``testbench run --set plant.P=...`` is the same run:
testbench/montecarlo.py); the serial in-process sweep for the parallel Poincaré sweep, and
brentq's own tolerance for its fixed point. Equality is exact: both sides run the same
floating-point operations on this machine (no digits are written into the test).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plant_models.leg import derive
from testbench import fmu_archive, sweep
from testbench.fmu import FmuComponent
from testbench.montecarlo import plan, run_one
from rigs.biped.poincare import load_setup
from rigs.biped.poincare import sweep as poincare_sweep

ROOT = Path(__file__).resolve().parents[1]
MU = "scenarios/leg_mu_disturbance.toml"
# 20 s: the 0.2 N.m pulse (17-18 s) and its response are inside; its recovery deadline
# (26 s) is not, so that criterion is "not evaluated" on both sides alike
SHORT = ["run.stop_time=20"]


def test_montecarlo_samples_equal_testbench_run_of_each_sample(fmu_path):
    fmu_path("Leg")
    p = plan(MU, runs=2, spread=0.05, seed=3, sets=SHORT)
    first = sweep.run_all(run_one, p.jobs, workers=2)
    kept = sweep._POOLS[2]
    again = sweep.run_all(run_one, p.jobs, workers=2)  # the kept pool, its kept FMU folders
    assert sweep._POOLS[2] is kept
    strip = lambda s: {k: v for k, v in s.items() if k != "wall_s"}  # noqa: E731
    assert [strip(s) for s in again] == [strip(s) for s in first]
    for job, s in zip(p.jobs, first):
        cmd = [str(Path(sys.executable).parent / "testbench"), "run", MU, "--json", "--quiet",
               "--out", "/dev/null"]
        for kv in job.sets:
            cmd += ["--set", kv]
        out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
        ref = json.loads(out.stdout)
        assert out.returncode == ref["exit_code"] == s["exit_code"], out.stderr
        assert ref["outcome"] == s["outcome"] and ref["steps"] == s["steps"]
        assert [{k: v for k, v in c.items() if k != "message"} for c in s["criteria"]] == \
            ref["criteria"]
        # the deviation from this leg's own equilibrium, from run's min/max of each angle
        th2o = derive.equilibrium(math.pi / 2, {k: v for k, v in job.params.items()})[0]
        for sig, o in (("plant.theta1", math.pi / 2), ("plant.theta2", th2o)):
            lo, hi = ref["signals"][sig]["min"], ref["signals"][sig]["max"]
            assert s["max_dev_deg"][sig] == pytest.approx(
                max(np.degrees(abs(hi - o)), np.degrees(abs(lo - o))), rel=0, abs=1e-12)


def test_reused_extractions_are_never_shared_by_live_components(fmu_path):
    leg = fmu_path("Leg")
    fmu_archive.reuse_extractions()
    try:
        a, b = FmuComponent("a", leg), FmuComponent("b", leg)
        ya, yb = a.start(0), b.start(0)
        assert a._unzip != b._unzip  # alive together: a folder (and library copy) each
        folders = {a._unzip, b._unzip}
        a.close()
        b.close()
        assert all(Path(f).is_dir() for f in folders)  # kept for the next component
        c = FmuComponent("c", leg)
        yc = c.start(0)
        assert c._unzip in folders
        # a reused folder's fresh instance starts where a new extraction's does
        assert np.array_equal(yc, ya) and np.array_equal(ya, yb)
        c.close()
    finally:
        fmu_archive.reuse_extractions(False)
    assert not any(Path(f).exists() for f in folders)  # removed once reuse ends


def test_parallel_poincare_sweep_equals_the_serial_one(fmu_path):
    fmu_path("Biped")
    # 4 points around the paper's fixed point (~1.60 rad/s): one bracket to refine
    s = load_setup("scenarios/biped_poincare.toml", [],
                   {"omega_min": 1.55, "omega_max": 1.65, "points": 4})
    serial = poincare_sweep(s, workers=1)
    parallel = poincare_sweep(s, workers=2)
    assert parallel["samples"] == serial["samples"]
    assert parallel["fixed_points"] == serial["fixed_points"]
    (fp,) = parallel["fixed_points"]
    # brentq stops with ω* within xtol = 1e-6 of the root; δλ' = λ' − 1 (about −0.45 here)
    # keeps |δλ(ω*)| below |λ' − 1| · 1e-6 (plus the one-step rounding, ~1e-12)
    from rigs.biped.poincare import lam

    assert abs(lam(s, fp["omega"]) - fp["omega"]) <= abs(fp["slope"] - 1) * 1e-6 + 1e-9
    assert fp["stable"] and 0 < fp["slope"] < 1


def test_poincare_workers_below_one_is_bad_input(fmu_path):
    fmu_path("Biped")
    out = subprocess.run([str(Path(sys.executable).parent / "testbench"), "poincare",
                          "scenarios/biped_poincare.toml", "--workers", "0", "--quiet"],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert out.returncode == 2, out.stderr
    assert "--workers" in out.stderr and "a whole number >= 1" in out.stderr
    assert "Traceback" not in out.stderr
