"""The generalised plant of the robust μ design: Fig. 3 with the ±x % box as real blocks and an
integrator on θ1 (issue 15 §2).

Changes from Fig. 3 (``controllers/mu_plant.py``):

- Δ2 (the paper's four 4 % scalars on A(3,1) … A(4,2)) is replaced by the leg's real
  parametric uncertainty over the box p = p₀ (1 + x δ), δ ∈ [−1, 1]⁹
  (``rigs/leg/mu_parametric.factors``): [A B](δ) = [A₀ B₀] + Σ δᵢ Uᵢ Vᵢᵀ, so w = Δ z with
  z = Vᵀ [x; u_act] and ẋ += U w; 14 scalar rows (L1 2, Lc1x 2, Lc1y 1, Lc2 2, M1 2, M2 2, I1 1,
  I2 1, Im 1). u_act is the torque after Δ1 (the amplifier's uncertainty): B's uncertainty acts on
  the torque the leg receives.
- The integrator state x_I = ∫ θ1 dt (rad·s, θ1 the deviation from θ1o) is a plant state,
  measured as the third measurement y3 = x_I + ε n3, and weighted in the performance output e_I = w_I x_I. A weighted
  integrated error is bounded at DC only if θ1 returns to θ1o under a constant disturbance, so
  every design with a finite μ holds θ1 with zero steady-state error, and the controller is
  K(s) on [y1, y2, ∫y1]: the integrator is explicit, outside K, where the implementation's
  anti-windup can reach it (``controllers/mu.py``). The implementation integrates the measured
  y1 = θ1 + W7 n1; the model integrates θ1 and lets ε n3 stand for the integrated encoder error
  (ε = W7(θ1) × 1 s, its rms over one second). Integrating W7 n1 in the model instead makes the
  integrator's row equal to y1's at s = 0 ([A − jωI, B1; C2, D21] loses row rank there, which
  SB10AD rejects: the integral of a measurement carries no information the measurement lacks).
  ε > 0 keeps D21 of full row rank.

Signal order (inputs -> outputs; ``blocks(n_par)`` is the partition of M = F_l(P, K)):

    inputs  w = [wΔ1 (1), wp (n_par), d1, d2, n1, n2, n3],  u
    outputs z = [zΔ1 (1), zp (n_par), e1, e2, e_I, u_pen, u̇_pen, θ̇2_pen],  y = [y1, y2, y3]
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import control
import numpy as np

from .mu_plant import LegPlant, _static, _tf
from .mu_weights import Weights

N_MEAS, N_CON = 3, 1
N_PERF_OUT, N_PERF_IN = 6, 5  # e1, e2, e_I, u_pen, u̇_pen, θ̇2_pen; d1, d2, n1, n2, n3


@dataclass(frozen=True)
class IntegralWeight:
    """e_I = w_I ∫θ1 dt, and the noise level ε of the measured integral (rad·s)."""

    w_i: float = 8.0
    eps: float | None = None  # None: W7(θ1) × 1 s


def blocks(n_par: int) -> tuple[tuple[int, int], ...]:
    """(rows, columns) of M per block: Δ1, the n_par real scalars, then performance."""
    return ((1, 1),) * (1 + n_par) + ((N_PERF_OUT, N_PERF_IN),)


def robust_plant(leg: LegPlant, w: Weights, facs: list[tuple[np.ndarray, np.ndarray]],
                 integral: IntegralWeight = IntegralWeight(),
                 perf_scale: float = 1.0) -> control.StateSpace:
    """P (module docstring) for the leg, the weights and the box factors (Uᵢ, Vᵢ) of
    ``mu_parametric.factors`` (per unit δ at the box's spread). ``perf_scale`` σ multiplies
    every performance output (e1, e2, e_I, u_pen, u̇_pen, θ̇2_pen): μ < 1 then means every
    weighted performance gain below 1/σ for every leg of the box (σ < 1: performance given up
    uniformly, by the factor 1/σ)."""
    U = np.hstack([u for u, _ in facs])
    V = np.hstack([v for _, v in facs])
    npar = U.shape[1]
    wp = [f"wp{i}" for i in range(npar)]
    zp = [f"zp{i}" for i in range(npar)]
    eps = integral.eps if integral.eps is not None else w.W7[0] * 1.0
    G = control.ss(leg.A, np.hstack([leg.B, leg.E, U]), np.eye(4), np.zeros((4, 3 + npar)),
                   inputs=["u_act", "f1", "f2", *wp], outputs=["x1", "x2", "x3", "x4"])
    integ = control.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], inputs=["x1"], outputs=["xi"])
    parts = [
        G, integ,
        control.summing_junction(["u", "wd1"], "u_act"),
        _tf(w.Wp1, "u", "zd1"),
        _static(np.hstack([V[:4].T, V[4:].T]), ["x1", "x2", "x3", "x4", "u_act"], zp),
        _tf(w.W3[0], "d1", "f1"), _tf(w.W3[1], "d2", "f2"),
        _tf(w.W6[0], "x1", "e1"), _tf(w.W6[1], "x2", "e2"),
        _static(np.array([[integral.w_i]]), ["xi"], ["ei"]),
        _tf(w.W1, "u", "upen"), _tf(w.W2, "u", "udpen"), _tf(w.W5, "x4", "thpen"),
        _static(np.array([[1, 0, 0, w.W7[0], 0, 0], [0, 1, 0, 0, w.W7[1], 0],
                          [0, 0, 1, 0, 0, eps]]),
                ["x1", "x2", "xi", "n1", "n2", "n3"], ["y1", "y2", "y3"]),
    ]
    ins = ["wd1", *wp, "d1", "d2", "n1", "n2", "n3", "u"]
    outs = ["zd1", *zp, "e1", "e2", "ei", "upen", "udpen", "thpen", "y1", "y2", "y3"]
    with warnings.catch_warnings():  # θ̇1 (x3) feeds only zp: fine
        warnings.simplefilter("ignore", UserWarning)
        P = control.interconnect(parts, inplist=ins, outlist=outs, inputs=ins, outputs=outs,
                                 name="leg_robust")
    C, D = np.array(P.C), np.array(P.D)
    rows = slice(1 + npar, 1 + npar + N_PERF_OUT)
    C[rows] *= perf_scale
    D[rows] *= perf_scale
    return control.ss(P.A, P.B, C, D, inputs=ins, outputs=outs)


def box_factors(theta1o: float, spread: float, params: dict | None = None):
    """The box's (Uᵢ, Vᵢ) at ±spread (``rigs/leg/mu_parametric``), and their repetitions."""
    from . import mu_box as mp

    facs = mp.factors(mp.derivatives(theta1o, spread, params))
    return facs, [u.shape[1] for u, _ in facs]


def dc_integral_bound(leg: LegPlant, w: Weights) -> float:
    """μ ≥ this for every controller with integral action on θ1 (the nominal leg, at DC).

    With θ1 held at θ1o under a constant d1 (what the integrator enforces), row 1 of
    h ẍ − g x = t gives g12 x2 = −f1: θ2 must move by f1/g12 whatever K does, and the
    performance block's gain at DC is at least |W6θ2(0) f1 / g12| / 1 (d1 of unit size)."""
    g = np.linalg.solve(leg.E[2:, :], leg.A[2:, :2])
    f1 = w.W3[0][0][-1] / w.W3[0][1][-1]
    w62 = w.W6[1][0][-1] / w.W6[1][1][-1]
    return float(abs(w62 * f1 / g[0, 1]))


__all__ = ["N_MEAS", "N_CON", "IntegralWeight", "blocks", "robust_plant", "box_factors",
           "dc_integral_bound"]
