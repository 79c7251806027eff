"""controllers/linear_loop.py: a leg controller as a linear system, and its loop's growth rate.

Oracles: for the μ design, the poles of the continuous loop (python-control ``feedback`` of
the linearised leg, ``mu_synthesis.leg_plant``, with the continuous controller of the file),
independent of the discretisations the growth rate goes through; for the LQR, the separation
principle: the loop's eigenvalues are the regulator's and the estimator's poles that
``control.dlqr`` / ``control.dlqe`` returned at design time. The end-to-end check is the FMU:
a leg on which the growth rate is positive falls before any disturbance.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
import scipy.linalg

from controllers import mu, mu_synthesis as ms
from controllers.linear_loop import CP, growth_rate, leg_zoh, loop_matrix
from plant_models.leg import derive
from rigs.leg.assemble import assemble
from testbench.montecarlo import Job, run_one
from testbench.scenario import load_scenario

#: Lc2 and M2 both +5 % (inside the Monte Carlo's ±5 % box): the μ loop's −0.825 ± 0.466j
#: pair, along the equilibrium family, turns unstable (+0.222 ± 0.689j; Lc2 alone +5 %:
#: −0.024 ± 0.803j)
HEAVY_LINK2 = {"Lc2": derive.PARAMS["Lc2"] * 1.05, "M2": derive.PARAMS["M2"] * 1.05}


def _lqr(params=None):
    sc = load_scenario("scenarios/leg_disturbance.toml", [])
    return assemble(sc, design_params={} if params is None else params).system.component(
        "controller")


def test_mu_growth_rate_is_the_slowest_pole_of_the_continuous_loop():
    f = mu.load(mu.DEFAULT_FILE)
    c = mu.MuController("c", f, 1e-3)
    for params in ({}, HEAVY_LINK2):
        leg = ms.leg_plant(f.theta1o, params)
        loop = control.feedback(control.ss(leg.A, leg.B, np.eye(2, 4), 0),
                                control.ss(f.A, f.B, f.C, f.D), sign=+1)
        slowest = max(np.linalg.eigvals(loop.A).real)
        assert growth_rate(c, f.theta1o, params) == pytest.approx(slowest, abs=1e-4)
    assert growth_rate(c, f.theta1o) == pytest.approx(-0.0712, abs=1e-4)  # README: −0.071
    assert growth_rate(c, f.theta1o, HEAVY_LINK2) > 0.1


def test_lqr_growth_rate_is_its_regulator_and_estimator_poles():
    """Separation principle: the loop's eigenvalues are those of Ad − Bd K (regulator) and of
    Ad (I − M C) (current estimator), for the gains the design holds.

    Both sides use the same K and M, so the tolerance is the eigenvalue solver's, from the
    conditioning of the problem: |δλ| ≤ n κ(λ) ε ‖·‖_F for each matrix (κ from the left and
    right eigenvectors), divided by Ts for the rate. The Riccati solutions themselves are
    ill-conditioned here (the encoder noise covariance is ~1e-8 rad², plus 1e-14): the gains,
    and the poles control.dlqe reports from its own gain, move by ~1e-8 in z (1e-5 rad/s)
    between OpenBLAS kernels, so those are only checked to that accuracy."""
    c = _lqr()
    d = c.design
    A, B, C, D, Ts = c.linear()
    Ap, Bp = leg_zoh(math.pi / 2, Ts)
    loop = loop_matrix(A, B, C, D, Ap, Bp)
    reg = d.Ad - d.Bd @ d.K
    est = d.Ad @ (np.eye(4) - d.M @ CP)

    def bound(M):  # first-order eigenvalue perturbation bound of any mode, in z
        w, vl, vr = scipy.linalg.eig(M, left=True, right=True)
        kappa = 1 / np.abs(np.sum(vl.conj() * vr, axis=0))
        return M.shape[0] * kappa.max() * np.finfo(float).eps * np.linalg.norm(M)

    poles = np.concatenate([np.linalg.eigvals(reg), np.linalg.eigvals(est)])
    expected = max(np.log(np.abs(poles))) / Ts
    tol = (bound(loop) + bound(reg) + bound(est)) / Ts
    assert tol < 1e-7  # well-conditioned enough for the identity to say something
    assert growth_rate(c, math.pi / 2) == pytest.approx(expected, abs=tol)
    # the poles the design reported, from dlqr/dlqe's own Riccati solves: a check that it
    # reported what it holds, at 1e-6 in z (a hundred times the spread between kernels)
    reported = np.concatenate([d.closed_loop_poles, d.estimator_poles])
    assert max(np.log(np.abs(reported))) / Ts == pytest.approx(expected, abs=1e-3)
    assert expected == pytest.approx(-2.056, abs=1e-3)  # foundation note: slowest −2.06 rad/s


def test_lqr_linear_is_the_controller_it_steps():
    """linear() against the component's own step, unsaturated, on random small angles."""
    c = _lqr()
    A, B, C, D, Ts = c.linear()
    assert Ts == 1e-3
    d = c.design
    c.start(0)
    rng = np.random.default_rng(1)
    c.step(0, 1_000_000, d.theta_o + rng.normal(scale=1e-4, size=2))
    xbar = c._w[:4].copy()
    for k in range(20):
        y = rng.normal(scale=1e-4, size=2)
        u = float(c.step(k, 1_000_000, d.theta_o + y)[0]) - d.teq
        assert u == pytest.approx(float((C @ xbar + D @ y)[0]), rel=1e-9, abs=1e-12)
        xbar = A @ xbar + B @ y


@pytest.mark.parametrize("params, falls", [({}, False), (HEAVY_LINK2, True)])
def test_a_positive_growth_rate_falls_before_any_pulse(fmu_path, params, falls):
    """The Monte Carlo's per-sample diagnosis against the FMU: 16 s of leg_mu_disturbance
    (the first pulse is at 17 s), the μ controller told the nominal leg."""
    fmu_path("Leg")
    sets = ("run.stop_time=16", *(f"plant.{k}={v!r}" for k, v in params.items()))
    s = run_one(Job(0, "scenarios/leg_mu_disturbance.toml", sets, dict(params), {}))
    assert (s["linear_growth_rad_s"] > 0) is falls
    assert (s["fell_at_s"] is not None) is falls
