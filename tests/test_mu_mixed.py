"""Mixed real/complex μ bounds (controllers/mu_mixed.py) on matrices whose μ is known, and the
leg's parametric LFT (rigs/leg/mu_parametric.py) against the leg's own linearisation.

Oracles: a real scalar block, where μ is |m| for real m and 0 otherwise (1 − δ m = 0 has a
real root only if m is real); two real scalars, where μ is solved exactly (``real_mu_2x2``:
the roots of a quadratic); and the ordering μ_real ≤ mixed upper ≤ complex upper, which holds
by construction (the complex bound is the mixed one at G = 0 and complex δ include the real
ones). Tolerances: 1e-6 relative where the bound is exact (BFGS's ftol 1e-12 on λ̄ = β²).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers import mu_mixed as mm
from controllers.mu_bounds import mu_upper
from plant_models.leg import derive
from rigs.leg import mu_parametric as mp


def test_scalar_real_block_is_exact():
    for m in (2.0, -0.7):
        assert mm.mixed_mu_upper(np.array([[m + 0j]]), [("r", 1)])[0] == pytest.approx(abs(m))
    # m with an imaginary part: no real δ makes 1 − δ m = 0, μ = 0; as complex it is |m|
    m = np.array([[1.0 + 1.0j]])
    assert mm.mixed_mu_upper(m, [("r", 1)])[0] == pytest.approx(0.0, abs=1e-6)
    assert mm.mixed_mu_upper(m, [("r", 1)], real_as_complex=True)[0] == pytest.approx(
        math.sqrt(2), rel=1e-6)


def test_two_real_scalars_against_the_exact_value_and_the_ordering():
    rng = np.random.default_rng(3)
    for _ in range(6):
        M = rng.standard_normal((2, 2)) + 1j * rng.standard_normal((2, 2))
        exact = mm.real_mu_2x2(M)
        up = mm.mixed_mu_upper(M, [("r", 1), ("r", 1)])[0]
        cplx = mm.mixed_mu_upper(M, [("r", 1), ("r", 1)], real_as_complex=True)[0]
        ref = mu_upper(M[None], ((1, 1), (1, 1)))[0][0]  # the D-K code's complex bound
        assert exact <= up * (1 + 1e-9) <= cplx * (1 + 1e-6)
        assert cplx == pytest.approx(ref, rel=1e-5)
        # real M: the D-G bound is exact for two real scalars here (checked, not a theorem
        # for every M; the exact value is the oracle)
        Mr = M.real.astype(complex)
        assert mm.mixed_mu_upper(Mr, [("r", 1), ("r", 1)])[0] == pytest.approx(
            mm.real_mu_2x2(Mr), rel=1e-6)


def test_exact_2x2_oracle_finds_a_singular_real_perturbation():
    """real_mu_2x2 itself: at δ = ±1/μ on its minimiser, det(I − M Δ) vanishes."""
    M = np.array([[0.5, 2.0], [-1.0, 0.3]])
    mu = mm.real_mu_2x2(M)
    found = False
    for d1 in np.linspace(-1 / mu, 1 / mu, 2001):
        d2 = (1 - M[0, 0] * d1) / (M[1, 1] - np.linalg.det(M) * d1)
        if abs(d2) <= 1 / mu * (1 + 1e-6):
            found = True
            assert abs(np.linalg.det(np.eye(2) - M @ np.diag([d1, d2]))) < 1e-9
    assert found


def test_pad_square_keeps_the_complex_block():
    rng = np.random.default_rng(0)
    M = rng.standard_normal((3, 2)) + 1j * rng.standard_normal((3, 2))
    P = mm.pad_square(M, 3, 2)
    assert P.shape == (3, 3)
    assert mm.mixed_mu_upper(P, [("c", 3)])[0] == pytest.approx(np.linalg.norm(M, 2), rel=1e-9)


def test_parametric_lft_matches_the_leg_to_first_order():
    """Σ δᵢ Uᵢ Vᵢᵀ reproduces [A B] of the leg linearised at p(δ): error O(δ²) (halving δ
    quarters it), and each factor's rank is at most 2 (only ẍ rows move)."""
    Ns = mp.derivatives()
    facs = mp.factors(Ns)
    assert all(1 <= u.shape[1] <= 2 for u, _ in facs)
    for N, (u, v) in zip(Ns, facs):
        assert np.allclose(u @ v.T, N, atol=1e-9 * np.abs(N).max())
        assert np.allclose(N[:2], 0)
    rng = np.random.default_rng(1)
    d = rng.uniform(-1, 1, len(mp.BOX))
    A0, B0, _ = derive.linearize(math.pi / 2)
    errs = []
    for scale in (1.0, 0.5):
        p = {k: derive.PARAMS[k] * (1 + 0.05 * scale * x) for k, x in zip(mp.BOX, d)}
        A, B, _ = derive.linearize(math.pi / 2, p)
        lin = np.hstack([A0, B0]) + sum(scale * x * N for x, N in zip(d, Ns))
        errs.append(np.abs(np.hstack([A, B]) - lin).max())
    assert errs[1] < 0.3 * errs[0]  # second order: ratio 0.25


def test_vertex_lower_bound_is_a_destabilising_perturbation():
    """The committed design at the box vertex the search found worst (link 2's mass moment up,
    link 1's down): scaled by α* it makes the first-order loop unstable (growth ≥ 0), slightly
    less does not, and α* < 1: the ±5 % box is not robustly stable for the nominal design (the
    Monte Carlo found 27 of 200 legs linearly unstable, controllers/README.md)."""
    from controllers import mu

    f = mu.load(mu.DEFAULT_FILE)
    K = (f.A, f.B, f.C, f.D)
    Ns = mp.derivatives()
    v = np.array([-1.0, -1, -1, 1, -1, 1, -1, 1, 1])  # L1 … Im, montecarlo.PHYSICAL order
    a = mp.critical_scale(K, f.theta1o, v, 0.05, Ns)
    assert a < 1
    A0, B0, _ = derive.linearize(f.theta1o)

    def growth(s):
        AB = np.hstack([A0, B0]) + sum(s * x * N for x, N in zip(v, Ns))
        return mp._growth(K, AB[:, :4], AB[:, 4:])

    assert growth(a) >= 0 > growth(a * 0.999)
