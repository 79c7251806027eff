"""The leg's linear loop, for a controller that can state itself as a linear system.

A leg controller may offer ``linear() -> (A, B, C, D, Ts)``: itself, unsaturated, as the
discrete system from y = θ − θo (rad, the two encoder angles) to u = τ − Teq (N·m) at its
period Ts (``controllers/lqr.py``, ``controllers/mu.py``). With the leg linearised at θ1o
(``plant_models/leg/linear.py``, ZOH at Ts: the torque is held over a period) the loop
is one matrix, state [xp; xk] with xp = (θ1, θ2, θ̇1, θ̇2) − equilibrium:

    xp⁺ = (Ap + Bp D Cp) xp + Bp C xk,    xk⁺ = B Cp xp + A xk,    Cp = [I₂ 0].

``growth_rate`` is its largest log|λ| / Ts (rad/s): above 0 the loop is unstable on that leg
whatever the start, before any disturbance, saturation or quantisation, which is what
``testbench montecarlo`` reports per sample (``linear_growth_rad_s``) to tell such legs from
the ones lost to a pulse.
"""

from __future__ import annotations

import math

import numpy as np

from plant_models.leg.linear import C as CP  # the encoders measure the two angles
from plant_models.leg.linear import linear_leg


def leg_zoh(theta1o: float, Ts: float, params: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(Ap, Bp): the leg (``params``: physical overrides, default the paper's) linearised at
    theta1o, torque input, ZOH at Ts (``LinearLeg.zoh``)."""
    return linear_leg(theta1o, params).zoh(Ts)


def loop_matrix(A, B, C, D, Ap, Bp) -> np.ndarray:
    """The loop's state matrix (module docstring); (A, B, C, D) the controller, positive
    feedback u = C xk + D y."""
    return np.block([[Ap + Bp @ D @ CP, Bp @ C], [B @ CP, A]])


def growth_rate(controller, theta1o: float, params: dict | None = None) -> float | None:
    """Largest log|λ| / Ts of the loop of ``controller`` with the leg of ``params``, rad/s;
    None if the controller has no ``linear()``."""
    linear = getattr(controller, "linear", None)
    if linear is None:
        return None
    A, B, C, D, Ts = linear()
    Ap, Bp = leg_zoh(theta1o, Ts, params)
    lam = np.abs(np.linalg.eigvals(loop_matrix(A, B, C, D, Ap, Bp)))
    return float(math.log(max(lam.max(), 1e-300)) / Ts)
