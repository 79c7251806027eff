"""``mu_dk.hinf_step`` is ``control.hinfsyn`` to the bit, from a later start of the same bisection.

Oracle: ``control.hinfsyn`` itself (python-control calls SLICOT SB10AD with γ = 1e100), run on
the same plant in the same process. Equality is exact (``==`` on γ, ``np.array_equal`` on the
controller's matrices): both are the same SB10AD code on the same inputs, and the claim under
test is that they walk the same sequence of γ values (controllers/mu_dk.py, ``hinf_step``).
That holds on any BLAS kernel, since it compares two runs of one build, never stored digits.
"""

from __future__ import annotations

import control
import numpy as np
import pytest

from controllers import mu_dk
from controllers import mu_synthesis as ms


def _same(P: control.StateSpace, nmeas: int = ms.N_MEAS, ncon: int = ms.N_CON) -> float:
    K0, _, g0, _ = control.hinfsyn(P, nmeas, ncon)
    K1, g1 = mu_dk.hinf_step(P)
    assert g1 == g0  # the same γ to the last bit
    for m in ("A", "B", "C", "D"):
        assert np.array_equal(getattr(K1, m), getattr(K0, m)), m
    return g0


def _small_plant(d11: float) -> control.StateSpace:
    """A 4-state generalised plant around the leg's N_CON controls and N_MEAS measurements
    (hinf_step's partition): one error and one disturbance more than those, D12 = [0; I],
    D21 = [0 I], D22 = 0, D11 = d11·(a fixed pattern); A has an unstable mode. Seeded (its
    γopt is about 3, so SB10AD's final scan in steps of 0.1 is short)."""
    nu, ny, n = ms.N_CON, ms.N_MEAS, 4
    nz, nw = nu + 1, ny + 1
    rng = np.random.default_rng(0)
    A = np.diag([1.0, -2.0, -5.0, -0.5]) + 0.3 * rng.standard_normal((n, n))
    B = rng.standard_normal((n, nw + nu))
    C = rng.standard_normal((nz + ny, n))
    D = np.zeros((nz + ny, nw + nu))
    D[:nz, :nw] = d11 * (np.eye(nz, nw) + 0.3 * rng.standard_normal((nz, nw)))
    D[1:nz, nw:] = np.eye(nu)  # D12 = [0; I]
    D[nz:, 1:nw] = np.eye(ny)  # D21 = [0 I]
    return control.ss(A, B, C, D)


@pytest.mark.parametrize("d11", [0.0, 0.2])
def test_small_plant_same_gamma_and_controller_as_hinfsyn(d11):
    g = _same(_small_plant(d11))
    assert 1 < g < 10  # a finite optimum, below every probe but the first


def test_a_probe_that_is_not_admissible_moves_up(monkeypatch):
    """With a first probe below γopt (JOB = 4 rejects it) the next one up is taken: the result
    is still hinfsyn's."""
    P = _small_plant(0.0)
    g = control.hinfsyn(P, ms.N_MEAS, ms.N_CON)[2]
    j_low = int(np.floor(np.log2(1e100 / (g / 4))))  # 1e100·2⁻ʲ below γopt/2: not admissible
    monkeypatch.setattr(mu_dk, "PROBE_EXPONENTS", (j_low,) + mu_dk.PROBE_EXPONENTS)
    _same(P)


@pytest.mark.slow
def test_the_margin_is_what_makes_it_exact(monkeypatch):
    """This plant's γmin (SB10AD's lower bound) is not 0 although D11 = 0: started at the
    probe × 2³⁰, 1e100·2⁻ᵏ − γmin no longer rounds to 1e100·2⁻ᵏ, SB10AD's step differs from
    hinfsyn's from the first test and so does its γ; at × 2⁵⁵ (``MARGIN_BITS``) it is the same.
    (So the tests above exercise the margin, not a plant for which any start would do; the
    leg's plants, with γmin = 0, exercise the start at the probe itself.) ~45 s here."""
    P = _small_plant(0.0)
    g = control.hinfsyn(P, ms.N_MEAS, ms.N_CON)[2]
    monkeypatch.setattr(mu_dk, "MARGIN_BITS", 30)
    assert mu_dk.hinf_step(P)[1] != g


@pytest.mark.slow
def test_leg_first_two_dk_steps_same_as_hinfsyn():
    """The leg's D-K plants with the design weights: the first step (P itself, 13 states) and
    the second (P scaled by the D-scales fitted to the first controller's μ), on the
    synthesis' default grid (mu_weights.DEFAULT_POINTS). Two hinfsyn runs from 1e100: ~30 s."""
    P = ms.generalized_plant(ms.leg_plant(), ms.DESIGN_WEIGHTS)
    _same(P)
    K, _ = mu_dk.hinf_step(P)
    omega = np.logspace(-3, 4, ms.DEFAULT_POINTS)
    an = ms.analyze_mu(P, K, omega)
    dtf, _ = ms._fit_all(omega, an, 4, 0.1)
    _same(ms.scaled_plant(P, dtf))
