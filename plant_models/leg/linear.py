"""The leg's linear model at an equilibrium: the one place that turns the physical parameters
into the matrices every linear study, controller and bound of the leg uses.

    from plant_models.leg.linear import linear_leg
    leg = linear_leg(math.pi / 2, {"M2": 8.58})   # LinearLeg: theta1o, theta2o, teq, A, B, E
    Ad, Bd = leg.zoh(0.001)                       # torque held over a period of 1 ms
    leg.C                                         # the encoders: y = (θ1, θ2) = C x

ẋ = A x + B u + E d, y = C x, about (θ1o, θ2o(p), Teq(p)): x = (θ1 − θ1o, θ2 − θ2o, ω1, ω2)
(rad, rad/s), u = T − Teq (N·m, the knee torque), d = (d1, d2) (N·m, the disturbance torques
on link 1 and link 2). The equilibrium is eqs. (2)–(3) of the paper corrected and A, B, E the
Jacobians of the generated equations of motion (``derive.equilibrium``, ``derive.linearize``).
:func:`physical` picks the leg's physical parameters out of a scenario's ``[plant]`` table;
:func:`from_mechanics` is the same model's structure at rest, A = [[0, I], [h⁻¹g, 0]],
built from H(θo) and −∂G/∂θ(θo) (``testbench analyze leg`` derives those itself, as a check).

Users: the LQR designs (``controllers/lqr.py``, ``lqr_integral.py``), the μ design's plant
(``controllers/mu_plant.LegPlant``), the linear loop and its growth rate
(``controllers/linear_loop.py``: the Monte Carlo diagnosis), the HIL bound (``hil/bound.py``),
``analyze leg`` and its torque-limit study (``rigs/leg/analyze*.py``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from . import PHYSICAL, derive

#: the encoders measure the two angles: y = C x
C = np.eye(2, 4)
C.flags.writeable = False


def physical(params: Mapping[str, object] | None) -> dict[str, float]:
    """The leg's parameters (``derive.PARAMS`` names) among ``params`` (a scenario's
    ``[plant]`` table, which also holds start values and solver settings), as floats."""
    return {k: float(v) for k, v in (params or {}).items() if k in derive.PARAMS}


def zoh(A: np.ndarray, B: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of (A, B) at Ts (s): the matrix exponential of
    [[A, B], [0, 0]] Ts (what ``control.c2d(..., method="zoh")`` computes through scipy)."""
    from scipy.linalg import expm

    n, m = A.shape[0], B.shape[1]
    big = np.zeros((n + m, n + m))
    big[:n, :n], big[:n, n:] = A, B
    e = expm(big * Ts)
    return e[:n, :n], e[:n, n:]


@dataclass(frozen=True)
class LinearLeg:
    """The leg linearised at (θ1o, θ2o, Teq); SI units, angles in rad (module docstring)."""

    theta1o: float
    theta2o: float
    teq: float
    A: np.ndarray  # 4×4
    B: np.ndarray  # 4×1, the knee torque
    E: np.ndarray  # 4×2, d1, d2

    @property
    def C(self) -> np.ndarray:
        """2×4: the measured angles."""
        return C

    def zoh(self, Ts: float) -> tuple[np.ndarray, np.ndarray]:
        """(Ad, Bd): the torque input held over each period Ts (s)."""
        return zoh(self.A, self.B, Ts)

    def zoh_disturbance(self, Ts: float) -> tuple[np.ndarray, np.ndarray]:
        """(Ad, Ed): the disturbance torques held over each period Ts (s)."""
        return zoh(self.A, self.E, Ts)


def linear_leg(theta1o: float = math.pi / 2, params: Mapping[str, object] | None = None) -> LinearLeg:
    """The leg of ``params`` (physical overrides of the paper's values; other keys ignored)
    linearised at θ1 = ``theta1o`` (rad). ValueError if no posture of link 2 balances it."""
    phys = physical(params)
    th2o, teq = derive.equilibrium(theta1o, phys)
    A, B, E = derive.linearize(theta1o, phys)
    return LinearLeg(theta1o, th2o, teq, A, B, E)


def from_mechanics(h: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, E) of h ẍ − g x = t at rest, from h = H(θo) (kg·m²) and g = −∂G/∂θ(θo)
    (N·m/rad, the paper's sign): the Coriolis terms are quadratic in ω and τ − G is zero at
    the equilibrium, so A = [[0, I], [h⁻¹g, 0]], B = [0; h⁻¹(0, 1)ᵀ], E = [0; h⁻¹]."""
    hinv = np.linalg.inv(h)
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    A[2:, :2] = hinv @ g
    B = np.zeros((4, 1))
    B[2:, 0] = hinv[:, 1]
    E = np.zeros((4, 2))
    E[2:] = hinv
    return A, B, E


__all__ = ["C", "PHYSICAL", "LinearLeg", "from_mechanics", "linear_leg", "physical", "zoh"]
