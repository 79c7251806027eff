"""The LQR with a model-free velocity estimate and, optionally, integral action on θ1.

Selected by options of the ``lqr`` controller (``controllers/lqr.py``)::

    [controller]
    type = "lqr"
    velocity = "difference"       # θ̇ from filtered differences of the encoder angles
    velocity_cutoff_rad_s = 100.0  # the first-order filter on those differences
    integral = true               # integral action on θ1, held while the torque saturates
    q_integral = 1e5              # LQR weight on ∫(θ1 − θ1o) dt
    integral_error_limit_deg = 0.05  # the error integrated is clipped to ± this

Why model-free: on the legs of the ±5 % box the baseline's Kalman filter, built on the
nominal model, is what loses the loop (shared note "robustness"; controllers/README.md,
Monte Carlo). Differences of the angles need no model, so the loop is the state-feedback
loop with a filter lag, whatever the leg.

Why integral action on θ1: a leg with one actuator holds one output; with ∫(θ1 − θ1o) in
the state, the only rest point of the loop has θ1 = θ1o, and a leg at rest with θ1 = θ1o is
at that leg's own equilibrium (θ2o(p), Teq(p)): the offset of a leg that is not the model is
removed, not just made small.

Design: the leg linearised at the told parameters (``model``, as the baseline), ZOH at Ts,
augmented with z⁺ = z + Ts (θ1 − θ1o); K = the discrete LQR gain of (Q, q_integral, R) by
``scipy.linalg.solve_discrete_are`` (slycot's solver fails on the augmented pair at 1 ms:
its integrator pole sits at z = 1).

Per step (y = θ − θo, angles from the encoders):
    v ← a v + b (y − y_prev), a = exp(−ωc Ts), b = (1 − a)/Ts;   y_prev ← y
    τ* = Teq − K [y; v; z];  τ = sat(τ*)
    z ← z + Ts sat(y1, e) if τ* is within the limit, else z held (conditional integration:
    the anti-windup for the 13.3 N·m limit).
The clip e (``integral_error_limit_deg``) is the second anti-windup: a pulse that pushes θ1
far off for a second would otherwise wind z by ∫y1 dt, and after the pulse the loop must
unwind the same area, θ1 (and θ2, ×4.5 along the equilibrium family) off on the other side
for seconds. Within ±e, which holds at rest and for the small-signal loop
(``linear()``), the integral is exact.
The filter starts at the first measurement (v = 0, y_prev = y); the integral starts
bumpless, at the z that makes the first command Teq of the told leg (z = −K_θ·y / K_z). A
leg released at rest at its own equilibrium (θ1o, θ2o(p)) reads an angle error of
θ2o(p) − θ2o on link 2, up to several degrees over the ±5 % box, which K_θ would turn into a
saturated first command; with z preloaded the leg starts near rest, and z then only has to
take up Teq(p) − Teq.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from plant_models.leg.linear import linear_leg
from testbench.errors import ComponentError


@dataclass(frozen=True)
class IntegralDesign:
    theta_o: np.ndarray  # (θ1o, θ2o) of the told leg, rad
    teq: float  # N·m, its equilibrium torque
    K: np.ndarray  # (5,): on θ1, θ2 (rad), θ̇1, θ̇2 (rad/s), ∫θ1 dt (rad·s)
    a: float  # velocity filter pole
    Ts: float
    closed_loop_poles: np.ndarray  # of the augmented state feedback, exact states


def augmented(Ad: np.ndarray, Bd: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """(Ad, Bd) with the integral of θ1 appended: z⁺ = z + Ts x1."""
    Aa = np.zeros((5, 5))
    Aa[:4, :4], Aa[4, 4], Aa[4, 0] = Ad, 1.0, Ts
    return Aa, np.vstack([Bd, [[0.0]]])


def design(theta1o: float, Ts: float, q: tuple[float, ...], q_integral: float | None,
           r: float, cutoff_rad_s: float, params: dict | None = None) -> IntegralDesign:
    """The gains; ``q_integral`` None: no integral (K[4] = 0, a 4-state LQR)."""
    leg = linear_leg(theta1o, params)
    th2o, teq = leg.theta2o, leg.teq
    Ad, Bd = leg.zoh(Ts)
    if q_integral is None:
        Aa, Ba, Q = Ad, Bd, np.diag(q)
    else:
        (Aa, Ba), Q = augmented(Ad, Bd, Ts), np.diag([*q, q_integral])
    R = np.array([[r]])
    P = scipy.linalg.solve_discrete_are(Aa, Ba, Q, R)
    K = np.linalg.solve(R + Ba.T @ P @ Ba, Ba.T @ P @ Aa)[0]
    poles = np.linalg.eigvals(Aa - Ba @ K[None, :])
    if not np.all(np.abs(poles) < 1.0):
        raise ValueError(f"the LQR gain does not stabilise the model (largest |z| "
                         f"{np.abs(poles).max():.9f})")
    K5 = np.concatenate([K, [0.0]]) if q_integral is None else K
    return IntegralDesign(np.array([theta1o, th2o]), teq, K5, math.exp(-cutoff_rad_s * Ts),
                          Ts, poles)


class IntegralLqrController:
    """Component: inputs theta1, theta2 (measured, rad); output tau (N·m, saturated)."""

    inputs = ("theta1", "theta2")
    outputs = ("tau",)

    def __init__(self, name: str, d: IntegralDesign, torque_limit: float,
                 error_limit: float = math.inf):
        self.name = name
        self.design = d
        self.limit = float(torque_limit)
        self.error_limit = float(error_limit)  # rad, the clip on the integrated error
        self._b = (1.0 - d.a) / d.Ts
        self._k = tuple(float(k) for k in d.K)
        self._o = (float(d.theta_o[0]), float(d.theta_o[1]))
        self._prev = (0.0, 0.0)  # y at the previous step
        self._v = (0.0, 0.0)  # the velocity estimate, rad/s
        self.z = 0.0  # ∫ sat(θ1 − θ1o) dt, rad·s
        self._out = np.zeros(1)

    def linear(self):
        """The unsaturated controller y → u = τ − Teq at Ts (``controllers/linear_loop.py``):
        state [y_prev (2), v (2), z] (without integral [y_prev, v]), u = C x + D y."""
        d, a, b = self.design, self.design.a, self._b
        Ky, Kv, Kz = d.K[:2], d.K[2:4], d.K[4]
        eye = np.eye(2)
        A = np.zeros((5, 5))
        A[2:4, 0:2], A[2:4, 2:4], A[4, 4] = -b * eye, a * eye, 1.0
        B = np.zeros((5, 2))
        B[0:2], B[2:4], B[4, 0] = eye, b * eye, d.Ts
        C = np.concatenate([b * Kv, -a * Kv, [-Kz]])[None, :]
        D = (-Ky - b * Kv)[None, :]
        if Kz == 0.0:  # no integral: z is not part of the controller (state [y_prev, v])
            return A[:4, :4], B[:4], C[:, :4], D, d.Ts
        return A, B, C, D, d.Ts

    def start(self, t0_ns: int) -> np.ndarray:
        self._started = False
        self.z = 0.0
        self._v = (0.0, 0.0)
        self._out[0] = self.design.teq
        return self._out.copy()

    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        d, k, a, b = self.design, self._k, self.design.a, self._b
        y1, y2 = float(u[0]) - self._o[0], float(u[1]) - self._o[1]
        if not self._started:  # at rest: no velocity from the first difference
            self._prev = (y1, y2)
            self._started = True
            if k[4] != 0.0:  # bumpless: the integral takes up the angle offset at the start
                self.z = -(k[0] * y1 + k[1] * y2) / k[4]
        v1 = a * self._v[0] + b * (y1 - self._prev[0])
        v2 = a * self._v[1] + b * (y2 - self._prev[1])
        self._v, self._prev = (v1, v2), (y1, y2)
        tau = d.teq - (k[0] * y1 + k[1] * y2 + k[2] * v1 + k[3] * v2 + k[4] * self.z)
        if not math.isfinite(tau):
            raise ComponentError(self.name, f"non-finite torque command at t = {t_ns * 1e-9:.6f} s")
        if tau > self.limit:
            tau = self.limit
        elif tau < -self.limit:
            tau = -self.limit
        else:  # integrate only while the command is within the limit (anti-windup)
            self.z += d.Ts * min(max(y1, -self.error_limit), self.error_limit)
        self._out[0] = tau
        return self._out

    def safe_stop(self) -> None:
        self._out[0] = 0.0

    def close(self) -> None:
        pass
