"""What the 13.3 N·m torque limit allows, on the linearised leg: which states can still be
brought back, the least peak torque a disturbance pulse needs, and whether a controller's
*unsaturated* response stays inside the recoverable set.

Recoverable set. The linearised leg ẋ = A x + B u + E d has two unstable modes (λ = 3.85 and
1.58 rad/s at θ1o = 90°); its stable modes decay by themselves, so a state x0 can be brought
back under u ∈ [u_min, u_max] (u = τ − Teq, so the band is −13.3 − Teq … 13.3 − Teq) exactly
when the unstable modal coordinates z = W x (W: left eigenvectors) can be driven to zero. With
u piecewise constant on a grid h (the ZOH of the sampled drive, an inner approximation of the
continuous-time set that converges as h → 0) and a horizon H that is several unstable time
constants long, that is a linear-programming feasibility problem in u_0 … u_{N−1}:

    W e^{AH} x0 + Σ_k W e^{A(H−(k+1)h)} B_h u_k = 0,   u_min ≤ u_k ≤ u_max.

Least peak torque. For a pulse d1 = a on [0, T], the least max_k |u_k| with the unstable modes
back at zero at T + H is the LP min s subject to the same equalities and −s ≤ u_k ≤ s. It is
a property of the leg alone: no controller, linear or not, can survive the pulse with less.

Controller check (``pulse_check``). Run the discrete closed loop (controller in its sampled
form, plant ZOH at the same period) *without* saturation and test recoverability at intervals.
If the trajectory leaves the recoverable set at t_exit while |u| was inside the band up to
t_exit, then the saturated loop is the same trajectory up to t_exit (saturation never acted),
so the real state is unrecoverable there whatever the controller does next: no anti-windup
scheme — by definition inactive while the command is not saturated — can save it. Only a
different linear response can. ``verdict``: ``"within_limits"`` (never leaves the set nor the
band: the saturated loop *is* the linear one, and survives), ``"lost_before_saturation"`` (the
case above), ``"exceeds_limit"`` (the command leaves the band first: saturation acts, and the
outcome depends on the saturated loop — anti-windup could matter; FMU runs decide).

All on the linearisation: a statement about small angles (the pulses of the leg scenarios
move θ by a few degrees); the FMU runs (bench/leg_survival.py) are the nonlinear check.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from scipy.optimize import linprog

from plant_models.leg.linear import linear_leg
from plant_models.leg.linear import zoh as _zoh  # exact ZOH via expm of [[A, B], [0, 0]]

#: ZOH grid of the LP's input (s) and the horizon after the pulse (s): 5 s is 19 time
#: constants of the slower unstable mode (1.58 rad/s) — longer changes nothing at 1e-9
LP_STEP_S, LP_HORIZON_S = 0.005, 5.0
TORQUE_LIMIT_NM = 13.3  # W1: the drive's limit in every leg scenario


@dataclass(frozen=True)
class LinearLeg:
    A: np.ndarray
    B: np.ndarray  # 4×1, knee torque
    E: np.ndarray  # 4×2, d1, d2
    u_min: float  # N·m, deviation from Teq
    u_max: float

    @classmethod
    def at(cls, A, B, E, teq: float, torque_limit: float = TORQUE_LIMIT_NM) -> "LinearLeg":
        """The linearisation at an equilibrium holding Teq, the band ±torque_limit about 0."""
        return cls(np.asarray(A, float), np.asarray(B, float), np.asarray(E, float),
                   -torque_limit - teq, torque_limit - teq)

    @cached_property
    def W(self) -> np.ndarray:
        """Rows: real left eigenvectors of the unstable modes (the plant's are real)."""
        lam, V = np.linalg.eig(self.A.T)
        keep = lam.real > 0
        if np.any(np.abs(lam[keep].imag) > 1e-9):
            raise ValueError("complex unstable modes: the modal LP needs real ones")
        return np.real(V[:, keep]).T


def leg(theta1o: float, params: dict | None, torque_limit: float = TORQUE_LIMIT_NM) -> LinearLeg:
    """The leg's linear model (``plant_models/leg/linear.py``) with its torque band."""
    m = linear_leg(theta1o, params)
    return LinearLeg.at(m.A, m.B, m.E, m.teq, torque_limit)


def _modal_columns(plant: LinearLeg, N: int, h: float) -> tuple[np.ndarray, np.ndarray]:
    """G (n_u × N): W Φ^(N−1−k) B_h per input step k; and W Φ^N (for x0)."""
    Phi, Bh = _zoh(plant.A, plant.B, h)
    W = plant.W
    cols, M = [], W.copy()
    for _ in range(N):  # M = W Φ^j for j = 0 … N−1, column N−1−j
        cols.append(M @ Bh[:, 0])
        M = M @ Phi
    return np.array(cols[::-1]).T, M


def recoverability_test(plant: LinearLeg, h: float = LP_STEP_S, horizon: float = LP_HORIZON_S):
    """x0 -> whether x0 can be brought back with u in the band (module docstring). The LP's
    matrix is built once here; each call solves one LP."""
    N = int(round(horizon / h))
    G, WPhiN = _modal_columns(plant, N, h)
    bounds = [(plant.u_min, plant.u_max)] * N

    def test(x0: np.ndarray) -> bool:
        r = linprog(np.zeros(N), A_eq=G, b_eq=-(WPhiN @ x0), bounds=bounds, method="highs")
        return r.status == 0

    return test


def recoverable(plant: LinearLeg, x0: np.ndarray, h: float = LP_STEP_S,
                horizon: float = LP_HORIZON_S) -> bool:
    """Whether x0 can be brought back with u in the band (one state; see recoverability_test)."""
    return recoverability_test(plant, h, horizon)(x0)


def min_peak_torque(plant: LinearLeg, amplitude: float, duration: float, channel: int = 0,
                    h: float = LP_STEP_S, horizon: float = LP_HORIZON_S) -> float:
    """The least peak |u| (N·m, about Teq) with which any controller survives the pulse."""
    N = int(round((duration + horizon) / h))
    G, _ = _modal_columns(plant, N, h)
    Phi, Eh = _zoh(plant.A, plant.E[:, [channel]], h)
    W = plant.W
    on = int(round(duration / h))
    # the disturbance's share of z(N): Σ_{k<on} W Φ^(N−1−k) E_h a
    drift, M = np.zeros(W.shape[0]), W @ np.linalg.matrix_power(Phi, N - on)
    for _ in range(on):
        drift += M @ Eh[:, 0] * amplitude
        M = M @ Phi
    c = np.r_[np.zeros(N), 1.0]
    eye = np.eye(N)
    A_ub = np.block([[eye, -np.ones((N, 1))], [-eye, -np.ones((N, 1))]])
    r = linprog(c, A_ub=A_ub, b_ub=np.zeros(2 * N), A_eq=np.hstack([G, np.zeros((G.shape[0], 1))]),
                b_eq=-drift, bounds=[(None, None)] * N + [(0, None)], method="highs")
    if r.status != 0:
        raise RuntimeError(f"min_peak_torque LP failed: {r.message}")
    return float(r.x[-1])


@dataclass(frozen=True)
class PulseCheck:
    controller: str
    amplitude_nm: float
    duration_s: float
    peak_nm: float  # |u| of the unsaturated response (about Teq)
    first_over_limit_s: float | None  # the unsaturated command first outside the band
    leaves_recoverable_s: float | None
    verdict: str

    def to_json(self) -> dict[str, Any]:
        r = lambda v: None if v is None else round(v, 4)  # noqa: E731
        return {"controller": self.controller, "amplitude_nm": self.amplitude_nm,
                "duration_s": self.duration_s, "peak_nm": r(self.peak_nm),
                "first_over_limit_s": r(self.first_over_limit_s),
                "leaves_recoverable_s": r(self.leaves_recoverable_s), "verdict": self.verdict}


def pulse_check(name: str, plant: LinearLeg, K: tuple[np.ndarray, ...], Ts: float,
                amplitude: float, duration: float, span: float = 4.0,
                every: float = 0.02) -> PulseCheck:
    """The unsaturated discrete loop x⁺ = Φ x + Γ u + Γ_d d, u = Ck ξ + Dk y, ξ⁺ = Ak ξ + Bk y
    (y = θ1, θ2) against a d1 pulse from t = 0; recoverability tested every ``every`` s."""
    Ak, Bk, Ck, Dk = (np.asarray(m, float) for m in K)
    Phi, Gam = _zoh(plant.A, np.hstack([plant.B, plant.E[:, :1]]), Ts)
    back = recoverability_test(plant)
    x, xi = np.zeros(4), np.zeros(Ak.shape[0])
    peak, over, lost = 0.0, None, None
    stride = max(1, int(round(every / Ts)))
    for k in range(int(round(span / Ts))):
        t = k * Ts
        y = x[:2]
        u = float((Ck @ xi + Dk @ y)[0])
        peak = max(peak, abs(u))
        if over is None and not plant.u_min <= u <= plant.u_max:
            over = t
        xi = Ak @ xi + Bk @ y
        d = amplitude if t < duration - 1e-12 else 0.0
        x = Phi @ x + Gam @ np.array([u, d])
        if lost is None and k % stride == 0 and not back(x):
            lost = t + Ts
    if over is None and lost is None:
        verdict = "within_limits"
    elif lost is not None and (over is None or lost <= over):
        verdict = "lost_before_saturation"
    else:
        verdict = "exceeds_limit"
    return PulseCheck(name, amplitude, duration, peak, over, lost, verdict)


def limit_report(plant: LinearLeg, controllers: dict[str, tuple], Ts: float,
                 amplitude: float = -0.5,
                 durations: tuple[float, ...] = (0.1, 0.2, 0.3, 1.0, 3.0)) -> dict[str, Any]:
    """The JSON block of ``testbench analyze leg``: least peak torques and the checks."""
    return {
        "band_nm": [round(plant.u_min, 4), round(plant.u_max, 4)],
        "lp_step_s": LP_STEP_S, "lp_horizon_s": LP_HORIZON_S,
        "min_peak_nm": [{"amplitude_nm": amplitude, "duration_s": T,
                         "peak_nm": round(min_peak_torque(plant, amplitude, T), 4)}
                        for T in durations],
        "pulse_checks": [pulse_check(n, plant, K, Ts, amplitude, 0.3).to_json()
                         for n, K in controllers.items()],
    }

