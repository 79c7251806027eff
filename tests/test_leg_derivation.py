"""The leg's Lagrangian derivation against the paper's printed equations, term by term.

Every erratum in plant_models/leg/README.md has a test here that shows it. Oracle numbers
come from the paper (Pannu, Becker, Kazerooni): §5 parameters and the measured steady state
θ1 ≈ 89.78°, θ2 ≈ −3.15°.
"""

import math

import numpy as np
import pytest
import sympy as sp

from tests.identity import zero as _zero

from plant_models.leg import derive as D
from plant_models.leg import paper

NUM = {D.P[k]: v for k, v in D.PARAMS.items()}


_RNG = np.random.default_rng(7)


def zero(expr, trials: int = 5) -> bool:
    return _zero(expr, trials, _RNG)


@pytest.fixture(scope="module")
def eqs():
    return D.derive()


def test_inertia_matrix_matches_paper(eqs):
    assert all(zero(eqs.H[i, j] - paper.H[i, j]) for i in range(2) for j in range(2))


def test_coriolis_paper_C11_and_C21_wrong(eqs):
    qd = sp.Matrix([D.w1, D.w2])
    # derived Christoffel C is a valid factorisation: C θ̇ equals the Lagrangian's terms,
    # and Ḣ − 2C is skew-symmetric (passivity)
    assert all(zero(e) for e in eqs.C * qd - eqs.c_vec)
    Hdot = eqs.H.diff(D.th2) * D.w2
    N = Hdot - 2 * eqs.C
    assert all(zero(e) for e in N + N.T)
    # the paper's printed C gives a different Coriolis vector ...
    assert not zero((paper.C * qd - eqs.c_vec)[0])
    assert not zero((paper.C * qd - eqs.c_vec)[1])
    # ... and is fixed by C11 = −2 h θ̇2 (not θ̇1) and C21 = +h θ̇1 (not −), h = M2 L1 Lc2 sin θ2
    h = D.M2 * D.L1 * D.Lc2 * sp.sin(D.th2)
    fixed = paper.C.copy()
    fixed[0, 0] = -2 * h * D.w2
    fixed[1, 0] = h * D.w1
    assert all(zero(e) for e in fixed * qd - eqs.c_vec)
    assert zero(paper.C[0, 1] - (-h * D.w2)) and paper.C[1, 1] == 0


def test_gravity_G2_matches_and_G1_has_Lc1x_on_the_wrong_side(eqs):
    assert zero(eqs.G[1] - paper.G[1])
    assert not zero(eqs.G[0] - paper.G[0])
    # the paper's G1 is what the derivation gives with Lc1x on the clockwise side
    assert zero(D.derive(side=-1).G[0] - paper.G[0])


def test_measured_steady_state_fixes_the_side_of_Lc1x():
    # paper §5: the leg settles at θ1 ≈ 89.78°, θ2 ≈ −3.15° about the design point θ1o = 90°
    th2_ccw, _ = D.equilibrium(math.pi / 2, side=+1)
    th2_cw, _ = D.equilibrium(math.pi / 2, side=-1)
    assert math.degrees(th2_ccw) == pytest.approx(-3.15, abs=0.05)  # tolerance: the paper's rounding + steady-state error
    assert math.degrees(th2_cw) == pytest.approx(+3.14, abs=0.05)   # the printed side: wrong sign
    # the centre of mass at the measured pose: 1.8 mm from the pivot (derived) vs 12.6 mm
    x = [math.radians(89.78), math.radians(-3.15), 0, 0]
    assert abs(D.com_x(x, side=+1)) < 0.002 < 0.01 < abs(D.com_x(x, side=-1))


def test_eq2_is_missing_a_minus_sign():
    # eq. (2) as printed equals the derived family only at θ1o = 90°, where cos θ1o = 0 and the
    # missing minus sign and the wrong Lc1x side cancel
    for deg in (80.0, 85.0, 90.0, 95.0):
        th1o = math.radians(deg)
        th2o, teq = D.equilibrium(th1o)
        printed = float(paper.eq2_cos.subs({paper.th1o: th1o, **NUM}))
        if deg == 90.0:
            assert printed == pytest.approx(math.cos(th1o + th2o), abs=1e-12)
        else:
            # the printed family does not put the centre of mass over the pivot
            th2p = math.acos(printed) - th1o
            assert abs(D.com_x([th1o, th2p, 0, 0])) > 1e-3
            assert abs(D.com_x([th1o, th2o, 0, 0])) < 1e-12
            # nor does it balance the paper's own G1 (so it is a sign slip, not a convention)
            G1p = float(paper.G[0].subs({D.th1: th1o, D.th2: th2p, **NUM}))
            assert abs(G1p) > 0.1
    # eq. (3) Teq = M2 g Lc2 cos(θ1o+θ2o) is right: it is G2 at the equilibrium
    th2o, teq = D.equilibrium(math.pi / 2)
    assert teq == pytest.approx(float(paper.eq3_Teq.subs({paper.th1o: math.pi / 2, paper.th2o: th2o, **NUM})), rel=1e-12)


def test_eq4_h11_argument_and_stiffness_sign(eqs):
    # H does not depend on θ1: h11 = H11(θ1o) as printed must read H11(θ2o)
    assert eqs.H.diff(D.th1) == sp.zeros(2, 2)
    h11_printed = float(eqs.H[0, 0].subs({D.th2: math.pi / 2, **NUM}))
    th2o, _ = D.equilibrium(math.pi / 2)
    h11_right = float(eqs.H[0, 0].subs({D.th2: th2o, **NUM}))
    assert abs(h11_printed - h11_right) > 0.5  # kg m², not a rounding difference
    # the printed g1, g2 are −∂G/∂θ of the derived (CCW-side) G: evidence for the side again,
    # and proof that eq. (4) needs h ẍ − g x = t (or g = +∂G/∂θ) to be a linearisation
    at = {D.th1: paper.th1o, D.th2: paper.th2o}
    dG = eqs.G.jacobian([D.th1, D.th2]).subs(at)
    assert zero(dG[0, 0] + paper.g1)
    assert zero(dG[0, 1] + paper.g2) and zero(dG[1, 0] + paper.g2) and zero(dG[1, 1] + paper.g2)


def _num(expr, th1o=math.pi / 2):
    th2o, _ = D.equilibrium(th1o)
    return float(sp.sympify(expr).subs({paper.th1o: th1o, paper.th2o: th2o, **NUM}))


def test_A_matrix_entry_32_is_wrong_others_right():
    A, B, _ = D.linearize(math.pi / 2)
    Ap = np.array([[_num(paper.A[i, j]) for j in range(4)] for i in range(4)])
    Bp = np.array([_num(paper.B[i]) for i in range(4)])
    for i, j in [(2, 0), (3, 0), (3, 1)]:
        assert Ap[i, j] == pytest.approx(A[i, j], rel=1e-10)
    assert np.allclose(Bp, B[:, 0], rtol=1e-10)
    # A(3,2): printed (h22 g12 − h12 g11)/Δ; derived (h22 − h12) g12 / Δ
    assert abs(Ap[2, 1] - A[2, 1]) > 1.0
    fixed = _num((paper.h22 - paper.h12) * paper.g12 / paper.Delta)
    assert fixed == pytest.approx(A[2, 1], rel=1e-10)


def test_controllability_condition_eq6_is_right():
    # det [B, AB, A²B, A³B] vanishes exactly when h11 g12 − h12 g11 does: check the ratio
    # is constant-signed and non-zero over the equilibrium family, and that eq. (6) is the
    # numerator of the determinant of the (M, b) pair
    for deg in (80.0, 90.0, 100.0):
        A, B, _ = D.linearize(math.radians(deg))
        ctrb = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(4)])
        assert np.linalg.matrix_rank(ctrb) == 4
        cond = _num(paper.eq6, math.radians(deg))
        assert abs(cond) > 1.0
    # and with a contrived parameter set where eq. (6) vanishes, the rank drops:
    # h11 g12 = h12 g11 — achieved symbolically by the identity rank[b, Mb] ∝ eq. (6)
    M = sp.Matrix(2, 2, sp.symbols("m11 m12 m21 m22"))
    hs = sp.Matrix([[sp.Symbol("h11"), sp.Symbol("h12")], [sp.Symbol("h12"), sp.Symbol("h22")]])
    gs = sp.Matrix([[sp.Symbol("g11"), sp.Symbol("g12")], [sp.Symbol("g12"), sp.Symbol("g12")]])
    b = hs.inv() * sp.Matrix([0, 1])
    Mm = hs.inv() * gs
    det = sp.Matrix.hstack(b, Mm * b).det() * hs.det() ** 2
    assert zero(det - (hs[0, 0] * gs[0, 1] - hs[0, 1] * gs[0, 0])) or \
        zero(det + (hs[0, 0] * gs[0, 1] - hs[0, 1] * gs[0, 0]))


def test_transfer_functions_eq7_eq8_gain_and_denominator():
    import control

    A, B, _ = D.linearize(math.pi / 2)
    for row, num_printed, gain_expr in ((0, paper.G1, -paper.h12 / paper.Delta),
                                        (1, paper.G2, paper.h11 / paper.Delta)):
        Cm = np.zeros((1, 4))
        Cm[0, row] = 1
        tf = control.ss2tf(control.ss(A, B, Cm, 0))
        num = np.trim_zeros(tf.num[0][0], "f")
        den = tf.den[0][0]
        # derived: gain · (s² − z²) / (s⁴ − (A31 + A42) s² + det A)
        assert num[0] / den[0] == pytest.approx(_num(gain_expr), rel=1e-9)
        assert den[2] / den[0] == pytest.approx(-(A[2, 0] + A[3, 1]), rel=1e-9)
        # zeros agree with the printed numerators
        zp = sorted(np.roots(sp.Poly(sp.numer(sp.together(num_printed)).subs(
            {paper.th1o: math.pi / 2, paper.th2o: D.equilibrium(math.pi / 2)[0], **NUM}), paper.s).all_coeffs()).astype(complex).real)
        assert np.allclose(sorted(np.roots(num).real), zp, rtol=1e-8)
    # the printed denominator uses A(3,1) + A(4,1): its poles are not the eigenvalues of A
    s2_printed = np.roots([1, -(A[2, 0] + A[3, 0]), np.linalg.det(A)])
    s2_true = np.roots([1, -(A[2, 0] + A[3, 1]), np.linalg.det(A)])
    assert np.allclose(sorted(np.sqrt(s2_true.astype(complex)).real),
                       sorted(np.abs(np.linalg.eigvals(A)))[::2], rtol=1e-8)
    assert not np.allclose(sorted(s2_printed.real), sorted(s2_true.real), rtol=1e-2)


def test_W4_disturbance_map_mixes_coordinates():
    # derived: a torque d2 on link 2 with its reaction on link 1 enters the θ2 (relative)
    # equation only, so the disturbance input matrix is h⁻¹ [[1, 0], [0, 1]]
    A, B, E = D.linearize(math.pi / 2)
    th2o, _ = D.equilibrium(math.pi / 2)
    h = np.array(D.derive().H.subs({D.th2: th2o, **NUM}), dtype=float)
    assert np.allclose(E[2:], np.linalg.inv(h), rtol=1e-10)
    W4 = np.linalg.inv(h) @ np.array(paper.W4_map, dtype=float)
    assert not np.allclose(E[2:], W4, atol=1e-3)
    # the printed [[1, −1], [0, 1]] is the map in absolute link angles (φ1 = θ1, φ2 = θ1 + θ2):
    # Q_φ = (d1 − d2, d2), which is right there but not after multiplying by h⁻¹ in θ
    S = np.array([[1, 0], [1, 1]])  # φ = S θ, so Q_θ = Sᵀ Q_φ
    assert np.allclose(S.T @ np.array(paper.W4_map, dtype=float), np.eye(2))


def test_generated_python_is_fresh_and_matches_sympy():
    # leg_numeric.py is committed generated code: it must be what derive.py generates now
    assert D.PYMODULE.read_text() == D.python_source()
    for deg in (85.0, 90.0, 97.0):
        for a, b in zip(D.linearize(math.radians(deg)), D.linearize_symbolic(math.radians(deg))):
            assert np.allclose(a, b, rtol=1e-12, atol=1e-12)
