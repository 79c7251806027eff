"""`testbench optimize-gait`: a 2-iteration run lowers J and keeps c1..c4 <= 0; σ_a is on the
zero-dynamics manifold of the polynomial outputs (oracle: the generated h, L_f h); bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from plant_models.biped import biped_numeric as gen
from plant_models.biped import derive
from testbench.cli import main
from testbench.optimize_gait import load, optimize, sigma_a

SCENARIO = "scenarios/biped_poincare.toml"


def test_sigma_a_is_on_the_zero_dynamics_of_the_outputs():
    # oracle: h^a and L_f h^a from the sympy-generated code vanish on S ∩ Z (1e-12: round-off)
    a = [0.512, 0.073, 0.035, -0.819, -2.27, 3.26, 3.11, 1.89]
    x = sigma_a(1.55, a, math.pi / 8)
    t = gen.hzd_terms(list(x), [*a, math.pi / 8], derive.pvec({}))
    np.testing.assert_allclose(t[:4], 0, atol=1e-12)


def test_two_iterations_lower_J_and_keep_the_constraints():
    # oracle: the definitions of §VI — the answer must be a closed-loop run with every c_i <= 0
    # and a lower J than the original outputs (6); J(a0) is this testbench's 1156 N²m²s
    # (README, "Section VI"), checked to 1 % so a changed controller or plant shows up here.
    setup, o = load(SCENARIO, [])
    res = optimize(setup, o["mu"], o["omega_hat"], 2, o["omega_min"], o["omega_max"],
                   with_fixed_point=False)
    assert res["before"]["J"] == pytest.approx(1156, rel=0.01)
    assert res["after"]["J"] < res["before"]["J"]
    assert max(res["after"]["c"]) <= 0
    assert res["after"]["lambda"] > o["omega_hat"]  # c1: λ(ω̂) > ω̂/0.99 > ω̂


@pytest.mark.parametrize("item, field", [
    ("optimize.nope=1", "optimize.nope"), ("optimize.mu=-1", "optimize.mu"),
    ("optimize.omega_min=2.0", "optimize.omega_min"), ("optimize.maxiter=2.5", "optimize.maxiter"),
    ("controller.epsilon=-0.1", "controller.epsilon"), ("plant.theta1d=2.0", "plant.theta1d")])
def test_bad_input_names_file_and_field(capsys, item, field):
    assert main(["optimize-gait", SCENARIO, "--json", "--set", item]) == 2
    out = json.loads(capsys.readouterr().out)
    assert out["outcome"] == "bad_input"
    assert f"{SCENARIO}: {field}: expected" in out["message"]


def test_bad_input_collects_every_problem(capsys):
    assert main(["optimize-gait", SCENARIO, "--json", "--set", "optimize.mu=-1",
                 "--set", "plant.theta1d=2.0"]) == 2
    msg = json.loads(capsys.readouterr().out)["message"]
    assert "optimize.mu" in msg and "plant.theta1d" in msg
