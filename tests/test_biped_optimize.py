"""`testbench optimize-gait`: the stated optimum is a converged, feasible, stable answer of §VI;
J is smooth at the finite-difference step; the paper's printed optimum is c1-feasible only from
§V's σ; σ_a is on the zero-dynamics manifold of the polynomial outputs; bad input."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from plant_models.biped import biped_numeric as gen
from plant_models.biped import derive
from testbench.cli import main
from rigs.biped.optimize_gait import PAPER, Problem6, load, optimize, original_a, sigma_a, z_scale

SCENARIO = "scenarios/biped_poincare.toml"
# the optimum of `testbench optimize-gait scenarios/biped_poincare.toml` (19 SLSQP iterations,
# plant_models/biped/README.md "Section VI"), printed to 7 digits
A_OPT = [0.4611163, -0.1259888, 2.667164, -4.971207, -4.453654, 2.194687, 39.15706, -51.97093]


def test_sigma_a_is_on_the_zero_dynamics_of_the_outputs():
    # oracle: h^a and L_f h^a from the sympy-generated code vanish on S ∩ Z (1e-12: round-off)
    a = PAPER["a_after"]
    x = sigma_a(1.55, a, math.pi / 8)
    t = gen.hzd_terms(list(x), [*a, math.pi / 8], derive.pvec({}))
    np.testing.assert_allclose(t[:4], 0, atol=1e-12)


def test_the_stated_optimum_is_where_slsqp_stops_and_halves_J():
    # oracle: §VI's definitions. Restarted at A_OPT, SLSQP (same ftol, gradients, margin)
    # terminates successfully without lowering J by more than 0.1 %: A_OPT is a KKT point of
    # this problem, not an iteration limit. Every c_i <= 0 as measured, and J is at least
    # 45 % below the original outputs' J (1156 N²m²s, README; 1 % so a changed plant shows).
    setup, o = load(SCENARIO, [])
    res = optimize(setup, replace(o, a0=tuple(A_OPT), maxiter=5), with_fixed_point=False)
    assert res["converged"], res["solver"]
    assert res["after"]["J"] == pytest.approx(res["before"]["J"], rel=1e-3)
    assert max(res["after"]["c"]) <= 0
    j0 = Problem6(setup, o.mu, o.omega_hat).eval(original_a(setup))["J"]
    assert j0 == pytest.approx(1156, rel=0.01)
    assert res["after"]["J"] <= 0.55 * j0


def test_evaluate_json_reports_a_stable_fixed_point_at_the_optimum(capsys):
    # oracle: Theorem 1 — |λ′| < 1 at the fixed point of λ on S ∩ Z^a; c1 active (its margin
    # is 1e-3 rad/s), the rest slack; ω* within 0.01 rad/s of the README's 1.588.
    a0 = "optimize.a0=[" + ",".join(repr(v) for v in A_OPT) + "]"
    assert main(["optimize-gait", SCENARIO, "--evaluate", "--json", "--set", a0]) == 0
    out = json.loads(capsys.readouterr().out)
    pt, fp = out["point"], out["fixed_point"]
    assert out["start"] == "zero_dynamics" and out["mu"] == 0.7
    assert all(c <= 0 for c in pt["c"]) and pt["c"][0] > -2e-3
    assert pt["lambda"] > out["omega_hat"] / 0.99
    assert fp["stable"] and abs(fp["slope"]) < 1
    assert fp["omega"] == pytest.approx(1.588, abs=0.01)


def test_J_is_smooth_at_the_finite_difference_step():
    # forward difference quotients of J along z_7 (a2_3 · θ1d^5, the smallest term) with steps
    # 1e-6 and 1e-4 agree to 1 %: the gradients SLSQP sees are not impact-time or sample noise.
    setup, o = load(SCENARIO, [])
    p = Problem6(setup, o.mu, o.omega_hat)
    sz = z_scale(setup.theta1d)
    z = original_a(setup) * sz
    j = p.eval(z / sz)["J"]
    q = []
    for h in (1e-6, 1e-4):
        zh = z.copy()
        zh[7] += h
        q.append((p.eval(zh / sz)["J"] - j) / h)
    assert q[0] == pytest.approx(q[1], rel=0.01)


def test_paper_optimum_meets_c1_only_from_the_section_v_sigma():
    # README "Section VI: our optimum vs Table I": Table I's a, from Δ(σ(1.55)) of §V (eq. 22
    # read literally): λ = 1.602, c1 = −0.036 < 0, J = 798; from Δ(σ_a(1.55)): c1 = +0.015.
    setup, o = load(SCENARIO, [])
    lit = Problem6(setup, o.mu, o.omega_hat, "sigma").eval(PAPER["a_after"])
    zd = Problem6(setup, o.mu, o.omega_hat, "zero_dynamics").eval(PAPER["a_after"])
    assert lit["c"][0] < -0.03 and zd["c"][0] > 0.01
    assert lit["J"] == pytest.approx(798, rel=0.01)


@pytest.mark.parametrize("item, field", [
    ("optimize.nope=1", "optimize.nope"), ("optimize.mu=-1", "optimize.mu"),
    ("optimize.omega_min=2.0", "optimize.omega_min"), ("optimize.maxiter=2.5", "optimize.maxiter"),
    ("optimize.start=paper", "optimize.start"), ("optimize.a0=[1,2]", "optimize.a0"),
    ("controller.epsilon=-0.1", "controller.epsilon"), ("plant.theta1d=2.0", "plant.theta1d")])
def test_bad_input_names_file_and_field(capsys, item, field):
    # a value given by --set is reported against "--set" (the loader's fields checker, as for
    # every section); a bad value in the file itself: tests/test_biped_sections.py
    assert main(["optimize-gait", SCENARIO, "--json", "--set", item]) == 2
    out = json.loads(capsys.readouterr().out)
    assert out["outcome"] == "bad_input"
    assert f"--set: {field}: expected" in out["message"]


def test_bad_input_collects_every_problem(capsys):
    assert main(["optimize-gait", SCENARIO, "--json", "--set", "optimize.mu=-1",
                 "--set", "plant.theta1d=2.0"]) == 2
    msg = json.loads(capsys.readouterr().out)["message"]
    assert "optimize.mu" in msg and "plant.theta1d" in msg
