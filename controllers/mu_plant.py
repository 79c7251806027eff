"""The leg's generalised plant P of Fig. 3 (paper §4–5) for the μ design.

Signal order (inputs -> outputs; ``BLOCKS`` is the partition of M = F_l(P, K)):

    inputs  w = [wΔ1 (1), wΔ2 (4), d1, d2, n1, n2],  u (knee torque deviation, N·m)
    outputs z = [zΔ1 (1), zΔ2 (4), e1, e2, u_pen, u̇_pen, θ̇2_pen],  y = [θ1, θ2] + W7 n

``leg_plant`` is the linearised leg (``plant_models/leg/linear.py``), ``generalized_plant`` builds P,
``dc_performance_bound`` is the DC proof that a weight set admits no controller with μ < 1.
"""

from __future__ import annotations

import math
import warnings

import control
import numpy as np

from plant_models.leg.linear import LinearLeg, linear_leg

from .mu_weights import PRINTED, Tf, Weights

#: partition of M: (rows = z dims, columns = w dims) per block; the last is performance
BLOCKS = ((1, 1), (1, 1), (1, 1), (1, 1), (1, 1), (5, 4))
WD2 = ["wd31", "wd32", "wd41", "wd42"]  # one scalar δ per uncertain entry A(i, j)
ZD2 = ["zd31", "zd32", "zd41", "zd42"]
N_MEAS, N_CON = 2, 1


def _tf(w: Tf, name_in: str, name_out: str) -> control.StateSpace:
    return control.ss(control.tf(list(w[0]), list(w[1])), inputs=[name_in], outputs=[name_out])


def _static(D: np.ndarray, ins: list[str], outs: list[str]) -> control.StateSpace:
    return control.ss(np.zeros((0, 0)), np.zeros((0, len(ins))), np.zeros((len(outs), 0)),
                      np.asarray(D, float), inputs=ins, outputs=outs)


def parametric_factors(A: np.ndarray, level: float,
                       relative: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Wp2 (2×4) and Wp3 (4×2) with δẍ = Wp2 Δ2 Wp3 [x1; x2], Δ2 = diag(δ31, δ32, δ41, δ42).

    As printed, Wp3 only selects [x1, x2, x1, x2] and Wp2 holds 4 % entries: δA(i,j) = 0.04 δij
    in s⁻². ``relative`` puts diag(A31, A32, A41, A42) into Wp3, δA(i,j) = 0.04 A(i,j) δij,
    the text's "4 % multiplicative" (15× larger on A31 = 15.07)."""
    L = level * np.array([[1.0, 1, 0, 0], [0, 0, 1, 1]])
    R = np.array([[1.0, 0], [0, 1], [1, 0], [0, 1]])
    if relative:
        R = np.diag([A[2, 0], A[2, 1], A[3, 0], A[3, 1]]) @ R
    return L, R


#: the leg linearised at its equilibrium: the leg's one linear model (plant_models/leg/linear.py)
LegPlant = LinearLeg


def leg_plant(theta1o: float = math.pi / 2, params: dict | None = None) -> LegPlant:
    """The leg of ``params`` (physical overrides) linearised at θ1o (``linear_leg``)."""
    return linear_leg(theta1o, params)


def generalized_plant(leg: LegPlant, w: Weights = PRINTED) -> control.StateSpace:
    """P of Fig. 3 (see the module docstring for the signal order)."""
    Lp, Rp = parametric_factors(leg.A, w.Wp2, w.Wp2_relative)
    Ep = np.vstack([np.zeros((2, 2)), np.eye(2)])
    G = control.ss(leg.A, np.hstack([leg.B, leg.E, Ep @ Lp]), np.eye(4), np.zeros((4, 7)),
                   inputs=["u_act", "f1", "f2", *WD2],
                   outputs=["x1", "x2", "x3", "x4"])
    parts = [
        G,
        control.summing_junction(["u", "wd1"], "u_act"),
        _tf(w.Wp1, "u", "zd1"),
        _static(Rp, ["x1", "x2"], ZD2),
        _tf(w.W3[0], "d1", "f1"), _tf(w.W3[1], "d2", "f2"),
        _tf(w.W6[0], "x1", "e1"), _tf(w.W6[1], "x2", "e2"),
        _tf(w.W1, "u", "upen"), _tf(w.W2, "u", "udpen"), _tf(w.W5, "x4", "thpen"),
        _static(np.array([[1, 0, w.W7[0], 0], [0, 1, 0, w.W7[1]]]),
                ["x1", "x2", "n1", "n2"], ["y1", "y2"]),
    ]
    ins = ["wd1", *WD2, "d1", "d2", "n1", "n2", "u"]
    outs = ["zd1", *ZD2, "e1", "e2", "upen", "udpen", "thpen", "y1", "y2"]
    with warnings.catch_warnings():  # θ̇1 (x3) is not penalised: an unused output, on purpose
        warnings.simplefilter("ignore", UserWarning)
        P = control.interconnect(parts, inplist=ins, outlist=outs, inputs=ins, outputs=outs,
                                 name="leg_fig3")
    return control.ss(P.A, P.B, P.C, P.D, inputs=ins, outputs=outs)



def dc_performance_bound(leg: LegPlant, weights: Weights) -> float:
    """A lower bound on μ valid for every stabilising controller, from the plant at s = 0.

    At DC the closed loop must satisfy −g x = [d1; u + d2] (h ẍ − g x = t, t = h E d here):
    row 1 has no actuator, so a constant d1 fixes g11 x1 + g12 x2 = −f1 whatever K does. The
    smallest weighted error is then min ‖W6(0) x‖ over that line, and μ ≥ ‖e‖/‖d‖ ≥ this.
    """
    hinv = leg.E[2:, :]
    g = np.linalg.solve(hinv, leg.A[2:, :2])
    f1 = weights.W3[0][0][-1] / weights.W3[0][1][-1]  # W3(0) for d1 = 1
    w6 = np.array([weights.W6[0][0][-1] / weights.W6[0][1][-1],
                   weights.W6[1][0][-1] / weights.W6[1][1][-1]])
    a = g[0] / w6  # in coordinates ξ = W6 x: a·ξ = −f1
    return float(abs(f1) / np.linalg.norm(a))

