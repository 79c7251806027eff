"""Absurd start values and disturbance sizes are bad input when the scenario loads (issue 18,
section 2, "accepted without a word"): exit 2 naming the field and the bound, never a fault
at run time. The class, across the leg and biped loaders: start rates, absolute start angles,
angle offsets, disturbance torques (rigs/leg/bounds.py), the biped's walk start rate and torso
offset and the Poincaré sweep's rates (rigs/biped/assemble.py, poincare.py), the leg's
theta1o_deg and [sensors] resolutions and noise (rigs/leg/sections.py: one count per turn,
a noise std of half a turn).

Oracles: the bounds' derivation in rigs/leg/bounds.py (1 rad per RK4 sub-step of the FMU's
internal_step, read here from the built FMU's model description; the least inertia of the
paper's leg, 2.80 kg.m², from the generated Jacobian). A value just inside a bound must run
without a fault (a real run of the Leg FMU), so the bound rejects nothing the plant carries.
Real subprocesses, the real FMUs.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from rigs.leg import bounds

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "testbench.cli"]
LEG = "scenarios/leg_disturbance.toml"
WALK = "scenarios/biped_walk.toml"


def validate(scenario: str, *sets: str) -> tuple[int, dict]:
    argv = [*CLI, "validate", scenario, "--json"]
    for s in sets:
        argv += ["--set", s]
    r = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert "Traceback" not in r.stderr, r.stderr
    return r.returncode, json.loads(r.stdout)


def test_the_rate_bound_is_the_fmus_internal_step(fmu_path):
    from fmpy import read_model_description

    md = read_model_description(str(fmu_path("Leg")))
    h = float(next(v.start for v in md.modelVariables if v.name == "internal_step"))
    assert h == bounds.FMU_INTERNAL_STEP_S
    assert bounds.rate_limit({}) == pytest.approx(1.0 / h)
    assert bounds.rate_limit({"internal_step": 1e-3}) == pytest.approx(1e3)


@pytest.mark.parametrize("scenario, key, value, bound", [
    (LEG, "initial.omega1", "1e300", "10000 rad/s"),
    (LEG, "initial.omega2", "-2e4", "10000 rad/s"),
    (LEG, "initial.theta2_deg", "1e300", "±180°"),
    (LEG, "initial.theta1_deg", "-181", "±180°"),
    (LEG, "plant.omega1_0", "1e300", "10000 rad/s"),
    (LEG, "plant.theta1_0", "1e300", "±pi rad"),
    (LEG, "disturbance[0].amplitude", "1e300", "N.m acting for 1 s"),
    (LEG, "disturbance[2].amplitude", "-1e6", "N.m acting for"),
    (LEG, "run.theta1o_deg", "1e300", "±180°"),
    (LEG, "plant.M1", "1e300", "an angle with an equilibrium on this leg"),
    (LEG, "sensors.theta1_noise_std", "1e300", "[0, 3.14159] rad"),
    (LEG, "sensors.theta2_noise_std", "4", "[0, 3.14159] rad"),
    (LEG, "sensors.theta1_resolution", "1e300", "[0, 6.28319] rad"),
    (WALK, "walk.omega_start", "1e300", "10000 rad/s"),
    (WALK, "walk.omega_start", "1e5", "10000 rad/s"),
    (WALK, "walk.theta3_offset", "1e300", "±pi rad"),
])
def test_an_absurd_value_is_bad_input_naming_field_and_bound(scenario, key, value, bound):
    code, doc = validate(scenario, f"{key}={value}")
    assert code == 2 and doc["outcome"] == "bad_input"
    problems = doc["scenarios"][0]["problems"] if "scenarios" in doc else [doc["message"]]
    hits = [p for p in problems if key in p]
    assert hits, problems
    assert bound in hits[0], hits[0]


def test_the_torque_bound_follows_the_least_inertia():
    # 2.80 kg.m2 for the paper's leg: the knee's reflected inertia n^2 Im = 60^2 * 0.002 =
    # 7.2 plus link 2 (I2 + M2 Lc2^2 = 1.15) against link 1's coupling; between the two
    # links' own inertias about their joints, so the grid minimum must lie in that range
    j = bounds.least_inertia({})
    assert 1.0 < j < 0.39 + 8.174 * 0.304 ** 2 + 60 ** 2 * 0.002
    heavier = bounds.least_inertia({"Im": 0.004})
    assert heavier > j  # more motor inertia: a larger torque is still representable


@pytest.mark.parametrize("sets", [
    ("initial.omega1=9000",),
    ("initial.omega2=-9000",),
    ("disturbance[0].amplitude=2e4",),
    ("sensors.theta1_noise_std=3.14", "sensors.theta2_resolution=6.28"),
])
def test_a_value_inside_the_bound_runs_without_a_fault(sets, tmp_path, fmu_path):
    code, doc = validate(LEG, *sets)
    assert code == 0, doc
    argv = [*CLI, "run", LEG, "--json", "--out", str(tmp_path / "r.mcap"), "--set",
            "run.stop_time=17.5"]
    for s in sets:
        argv += ["--set", s]
    r = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=600)
    out = json.loads(r.stdout)
    assert out["outcome"] != "fault" and r.returncode in (0, 1), r.stderr
