"""The biped's sympy derivation against the paper's printed formulas (Grizzle, Abba, Plestan).

Every erratum in plant_models/biped/README.md has a test here. Identities are checked at
random points (|difference| < 1e-9), as in tests/test_leg_derivation.py; the printed
impact formulas are the Appendix's, the determinant is §III's.
"""

import math

import numpy as np
import pytest
import sympy as sp

from tests.identity import zero as _zero

from plant_models.biped import biped_numeric as gen
from plant_models.biped import derive as D
from plant_models.biped import paper

_RNG = np.random.default_rng(11)
PV = D.pvec()


def zero(expr, trials: int = 5) -> bool:
    return _zero(expr, trials, _RNG)


@pytest.fixture(scope="module")
def eqs():
    return D.derive()


def test_lagrangian_eq25_omega1_squared_coefficient_is_wrong(eqs):
    # every other term of (25) matches the geometry of Fig. 1 ...
    diff = sp.expand(eqs.L - paper.L)
    assert sp.simplify(diff - (D.MT - D.MH) * D.r**2 * D.w[0] ** 2 / 2) == 0
    # ... the ω1² coefficient is ½·Σ(mass · distance² from the stance foot) =
    # m(r/2)²/2 + M_H r²/2 + m r²/2 + M_T r²/2 = (5/8 m + M_H/2 + M_T/2) r², not (5/8 m + M_H) r²
    coeff = sp.Poly(sp.expand(eqs.T), D.w[0]).coeff_monomial(D.w[0] ** 2)
    assert sp.simplify(coeff - (sp.Rational(5, 8) * D.m + D.MH / 2 + D.MT / 2) * D.r**2) == 0
    printed = sp.Poly(sp.expand(paper.L), D.w[0]).coeff_monomial(D.w[0] ** 2)
    assert sp.simplify(printed - (sp.Rational(5, 8) * D.m + D.MH) * D.r**2) == 0
    # with section V's masses the printed inertia of the stance leg is 10 % high: 18.125 vs 15.625 kg m² (×2)
    num = {D.P[k]: v for k, v in D.PARAMS.items()}
    assert float((2 * printed).subs(num)) == pytest.approx(2 * 18.125)
    assert float((2 * coeff).subs(num)) == pytest.approx(2 * 15.625)


def test_equations_of_motion_are_lagranges(eqs):
    res, a = eqs.lagrange_residual()
    model = eqs.D * a + eqs.c_vec + eqs.G - eqs.B * D.u
    assert all(zero(e) for e in res - model)
    # Christoffel C: Ḋ − 2C is skew-symmetric
    Ddot = sum((eqs.D.diff(q) * wi for q, wi in zip(D.th, D.w)), sp.zeros(3, 3))
    N = Ddot - 2 * eqs.C
    assert all(zero(e) for e in N + N.T)


def test_B_eq26_follows_from_virtual_work(eqs):
    assert eqs.B == paper.B


def test_impact_map_matches_appendix_formulas():
    """Independent derivation (extended coordinates, impulse at the swing foot) == the
    Appendix's ω⁺ to 1e-12 at random states (and at σ(1.6))."""
    f = sp.lambdify([*D.th, *D.w, *D.P.values()], [paper.w1_plus, paper.w2_plus, paper.w3_plus])
    points = [D.sigma(1.6, math.pi / 8, math.pi / 6)]
    points += [np.r_[_RNG.uniform(-0.6, 0.6, 3), _RNG.normal(0, 2, 3)] for _ in range(6)]
    for x in points:
        om = D.impact(x)["omega"]
        np.testing.assert_allclose(om, f(*x, *PV), rtol=1e-12, atol=1e-12)


def test_impact_conserves_angular_momenta():
    """Angular momentum about the new stance foot (whole robot), and about the hip of the
    leaving leg and of the torso, are conserved: the ground impulse acts at the new stance
    foot only and the motors are not impulsive."""
    x = D.sigma(1.4, math.pi / 8, math.pi / 6)
    x[2] += 0.1
    x[5] = 0.3
    imp = D.impact(x)
    eqs = D.derive()
    q, foot_v = x[:3], imp["foot_v"]
    num = {D.P[k]: v for k, v in D.PARAMS.items()}

    def momenta(qdot_e):
        subs = {**num, **dict(zip(D.th, q)), D.xf: 0, D.yf: 0}
        qe = sp.Matrix([*D.th, D.xf, D.yf])
        pivot = eqs.swing_foot.subs(subs)
        hip = eqs.points["hip"][1].subs(subs)
        out = []
        for about, which in ((pivot, ("stance", "hip", "swing", "torso")), (hip, ("stance",)),
                             (hip, ("torso",))):
            h = 0.0
            for name in which:
                mass, p = eqs.points[name]
                v = (p.jacobian(qe).subs(subs) * sp.Matrix(qdot_e))
                d = p.subs(subs) - about
                h += float(mass.subs(num)) * float(d[0] * v[1] - d[1] * v[0])
            out.append(h)
        return np.array(out)

    before = momenta([*x[3:], 0.0, 0.0])
    after = momenta([*imp["omega"], *foot_v])
    np.testing.assert_allclose(after, before, rtol=1e-12, atol=1e-12)
    # no slip, no rebound: the new stance foot is at rest after the impact
    E = np.array(gen.impact_E(x, PV)).reshape(2, 5)
    assert np.abs(E @ np.r_[imp["omega"], foot_v]).max() < 1e-12
    # leg swap, eq. (5)
    assert list(imp["x_plus"][:3]) == [x[1], x[0], x[2]]
    assert list(imp["x_plus"][3:]) == [imp["omega"][1], imp["omega"][0], imp["omega"][2]]


def test_decoupling_determinant_is_printed_times_det_D():
    """§III prints det L_gL_fh = −r(r M_H + r m + r M_T + l M_T cos(θ1 − θ3)); the derived
    determinant for outputs (6) is that divided by det D(θ) > 0 (the printed expression is
    det(L_gL_fh)·det D, so the invertibility conclusion stands)."""
    a = [math.pi / 6, 0, 0, 0, 0, 0, 0, 0, math.pi / 8]
    f = sp.lambdify([D.th[0], D.th[2], *D.P.values()], paper.det_decoupling)
    for _ in range(5):
        x = np.r_[_RNG.uniform(-0.8, 0.8, 3), _RNG.normal(0, 2, 3)]
        A = np.array(gen.hzd_terms(x, a, PV)[4:8]).reshape(2, 2)
        det_d = np.linalg.det(np.array(gen.mass(x, PV)).reshape(3, 3))
        assert det_d > 0
        assert np.linalg.det(A) * det_d == pytest.approx(f(x[0], x[2], *PV), rel=1e-10)
        assert abs(np.linalg.det(A) - f(x[0], x[2], *PV)) > 1.0  # not the same number


def test_hzd_terms_equal_finite_differences_of_the_model():
    """ÿ from the generated L_f²h + L_gL_fh u equals the second derivative of h along the
    generated rhs (central differences, tolerance 1e-5 relative), polynomial outputs."""
    a = list(_RNG.normal(0, 0.5, 8)) + [math.pi / 8]
    for _ in range(3):
        x = np.r_[_RNG.uniform(-0.5, 0.5, 3), _RNG.normal(0, 1.5, 3)]
        uu = _RNG.normal(0, 30, 2)
        t = gen.hzd_terms(x, a, PV)
        ydd = np.array(t[8:10]) + np.array(t[4:8]).reshape(2, 2) @ uu
        xd = D.rhs(x, uu)
        # ẏ = J ω: check Lfh by a directional difference of h, then ÿ by one of Lfh along ẋ
        eps = 1e-6
        hp = np.array(gen.hzd_terms(x + eps * xd, a, PV)[:4])
        hm = np.array(gen.hzd_terms(x - eps * xd, a, PV)[:4])
        np.testing.assert_allclose((hp[:2] - hm[:2]) / (2 * eps), t[2:4], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose((hp[2:4] - hm[2:4]) / (2 * eps), ydd, rtol=1e-5, atol=1e-5)


def test_generated_c_is_current():
    assert D.HEADER.read_text() == D.c_source()
    assert D.PYMODULE.read_text() == D.python_source()
