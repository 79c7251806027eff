"""The Freudenberg–Looze integral (paper eq. 10) evaluated on a closed loop.

Which sensitivity. §3 defines S = e1/d1 = 1/(1 + G1 K_eq) (eq. 9): d1 is a disturbance at the
plant *output* θ1, e1 the regulation error of θ1, and K_eq "the system in the large dashed box",
i.e. the 2-input controller K = [K1 K2] with the θ2 loop closed inside it. With this bench's
positive-feedback convention u = K y (``controllers/mu.py``) that is the (1, 1) entry of the
output sensitivity, S = [(I − G K)⁻¹]₁₁ = (1 − G2 K2)/(1 − K G), K_eq = K1/(1 − G2 K2). It is
the only loop transfer the integral can be about: the Poisson integral at z1 needs S(z1) = 1,
and G1(z1) = 0 gives exactly that for e1/d1 (not for the input sensitivity 1/(1 − K G), which
is K2(z1) G2(z1)-dependent at z1).

What the integral equals. For a stable closed loop, with q the zeros of S in the open RHP,
Poisson–Jensen gives exactly

    ∫₀^∞ log|S(jω)| 2z1/(z1² + ω²) dω = π log|S(z1)| + π Σ_q log|(q̄ + z1)/(q − z1)|,

and log|S(z1)| = 0. The paper's right side is this sum with q = p1, p2, the RHP poles of G1:
true when the zeros of S are the RHP poles of the loop gain G1 K_eq, e.g. a controller that
measures θ1 only (then LHS = RHS + one term per RHP controller pole, so LHS ≥ RHS; the
existing test in tests/test_analyze.py). With both angles fed back it is *not*: write
G_i = n_i/d, K_i = a_i/c; then K_eq = a1 d/(d c − n2 a2) carries the plant's own poles as zeros,
they cancel p1, p2 in G1 K_eq, and the RHP zeros of S are the roots of d c − n2 a2: the
unstable poles of the loop closed through θ2 alone (eig(A_cl − B_cl C_cl) below). The paper's
premise "K_eq with stable internal dynamics" fails for any K with K2 ≠ 0, so eq. (10) is then
neither an identity nor a bound: LHS may fall below RHS (both committed controllers do). We
report LHS, RHS, LHS ≥ RHS, the zeros q of S and the Poisson–Jensen value, which must equal
LHS (the self-check).

Continuous loop (the μ controller: its file is the continuous design, and μ was computed on the
continuous loop): trapezoid on a log grid, ω in [1e-4, 1e5] rad/s. Sampled loop (LQR: designed
by dlqr on the ZOH plant, so the discrete loop *is* the design): S(e^{jωT}) for ω up to the
Nyquist frequency π/T, against the discrete counterpart of eq. (10) (Sung & Hara 1988):

    ∫₀^{π/T} log|S(e^{jωT})| P(ζ, ωT) T dω = π Σ log|(1 − π̄ ζ)/(ζ − π)|,
    P(ζ, θ) = (ζ² − 1)/(ζ² − 2ζ cos θ + 1),

ζ the real zero of the ZOH-sampled G1 outside the unit circle (= e^{z1 T} for this plant), π
the sampled poles e^{pT} outside it. As T → 0 the kernel tends to 2z1/(z1² + ω²) dω and the
right side to eq. (10)'s, so the sampled numbers are comparable with the continuous ones;
both are reported.

Tolerance (``tolerance`` in the JSON): |I_N − I_N/2| (trapezoid on all vs every other point,
an error estimate the trapezoid's h² convergence makes conservative) + the dropped head
ω_min·k(0)·(|log|S(ω_min)|| + 2) (log|S| ~ a + b log ω there with |b| ≤ 2) + the dropped tail
|log|S(ω_max)||·2z1/ω_max (continuous only; the sampled integral ends at Nyquist).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

OMEGA_MIN, OMEGA_MAX, POINTS = 1e-4, 1e5, 8001
#: the leg scenarios' controller period (scenarios/leg_*.toml: step = 0.001 s)
LQR_PERIOD_S = 0.001
#: the sensitivity, in words, for the JSON and the report
SENSITIVITY = ("S = e1/d1 = [(I - G K)^-1]_11: output disturbance on theta1 to its error, both "
               "angles fed back (eq. 9, K_eq = K1/(1 - G2 K2))")

Status = Literal["stable", "unstable", "not_evaluated"]


def _cpx(z) -> list[float]:
    z = complex(z)
    return [z.real, z.imag]


def _num(x) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


@dataclass(frozen=True)
class LoopFL:
    """Eq. (10) for one controller. ``lhs``… are None unless ``status`` is "stable"."""

    controller: str
    source: str
    loop: Literal["continuous", "discrete"]
    sample_period_s: float | None
    status: Status
    reason: str | None = None
    z1: float | None = None
    rhs: float | None = None          # eq. (10) (continuous) / its sampled counterpart
    rhs_eq10: float | None = None     # eq. (10) for G1, continuous, always
    lhs: float | None = None
    tolerance: float | None = None
    poisson_jensen: float | None = None
    rhp_zeros_of_S: np.ndarray = field(default_factory=lambda: np.zeros(0, complex))
    stability_margin: float | None = None  # −max Re λ (continuous), 1 − max|λ| (discrete)
    grid: tuple[float, float, int] = (OMEGA_MIN, OMEGA_MAX, POINTS)

    @property
    def lhs_ge_rhs(self) -> bool | None:
        if self.lhs is None or self.rhs is None or self.tolerance is None:
            return None
        return bool(self.lhs >= self.rhs - self.tolerance)

    @property
    def matches_poisson_jensen(self) -> bool | None:
        if self.lhs is None or self.poisson_jensen is None or self.tolerance is None:
            return None
        return bool(abs(self.lhs - self.poisson_jensen) <= self.tolerance)

    def to_json(self) -> dict[str, Any]:
        return {
            "controller": self.controller, "source": self.source, "loop": self.loop,
            "sample_period_s": self.sample_period_s, "status": self.status,
            "reason": self.reason, "sensitivity": SENSITIVITY, "z1": _num(self.z1),
            "lhs": _num(self.lhs), "rhs": _num(self.rhs), "rhs_eq10": _num(self.rhs_eq10),
            "lhs_ge_rhs": self.lhs_ge_rhs, "tolerance": _num(self.tolerance),
            "poisson_jensen": _num(self.poisson_jensen),
            "matches_poisson_jensen": self.matches_poisson_jensen,
            "rhp_zeros_of_S": [_cpx(q) for q in self.rhp_zeros_of_S],
            "stability_margin": _num(self.stability_margin),
            "grid": {"omega_min": self.grid[0], "omega_max": self.grid[1],
                     "points": self.grid[2]},
        }


# ---------------------------------------------------------------- the loop


def sensitivity_ss(Ap, Bp, Ak, Bk, Ck, Dk):
    """(A, B, C, D) of S = e1/d1 for x⁺ = Ap x + Bp u, y = [x1; x2] + [d1; 0], u = Ck xk + Dk y,
    xk⁺ = Ak xk + Bk y, e1 = y1. Same algebra for ẋ and for a sample step."""
    n, m = Ap.shape[0], Ak.shape[0]
    C = np.eye(n)[:2]
    e1 = np.array([[1.0], [0.0]])
    A = np.block([[Ap + Bp @ Dk @ C, Bp @ Ck], [Bk @ C, Ak]]) if m else Ap + Bp @ Dk @ C
    B = np.vstack([Bp @ Dk @ e1, Bk @ e1]) if m else Bp @ Dk @ e1
    Cs = np.hstack([C[:1], np.zeros((1, m))])
    return A, B, Cs, np.ones((1, 1))


def _response(A, B, C, D, s: np.ndarray) -> np.ndarray:
    """C (sI − A)⁻¹ B + D at each s (complex array), SISO."""
    n = A.shape[0]
    lhs = s[:, None, None] * np.eye(n) - A
    X = np.linalg.solve(lhs, np.broadcast_to(B.astype(complex), (len(s), n, 1)))
    return (C @ X)[:, 0, 0] + D[0, 0]


def _trapz_with_estimate(f: np.ndarray, x: np.ndarray) -> tuple[float, float]:
    full = float(np.trapezoid(f, x))
    half = float(np.trapezoid(f[::2], x[::2])) if len(x) % 2 else float(
        np.trapezoid(f[:-1:2], x[:-1:2]) + np.trapezoid(f[-2:], x[-2:]))
    return full, abs(full - half)


def continuous_fl(controller: str, source: str, A, B, K, z1: float, rhs: float | None,
                  points: int = POINTS) -> LoopFL:
    """Eq. (10) on the continuous loop; K = (Ak, Bk, Ck, Dk) with u = K y (positive feedback)."""
    Acl, Bcl, Ccl, Dcl = sensitivity_ss(A, B, *K)
    poles = np.linalg.eigvals(Acl) if Acl.size else np.zeros(0)
    margin = float(-poles.real.max()) if len(poles) else math.inf
    base = dict(controller=controller, source=source, loop="continuous", sample_period_s=None,
                z1=z1, rhs=rhs, rhs_eq10=rhs, stability_margin=margin,
                grid=(OMEGA_MIN, OMEGA_MAX, points))
    if margin <= 0:
        return LoopFL(status="unstable", reason="closed-loop pole in the closed RHP", **base)
    w = np.logspace(math.log10(OMEGA_MIN), math.log10(OMEGA_MAX), points)
    logS = np.log(np.abs(_response(Acl, Bcl, Ccl, Dcl, 1j * w)))
    kern = 2 * z1 / (z1**2 + w**2)
    lhs, est = _trapz_with_estimate(logS * kern, w)
    head = w[0] * kern[0] * (abs(logS[0]) + 2)
    tail = abs(logS[-1]) * 2 * z1 / w[-1]
    zeros = np.linalg.eigvals(Acl - Bcl @ Ccl / Dcl[0, 0])  # S = 0 ⇔ e1 = 0 with d1 ≠ 0
    q = np.sort_complex(zeros[zeros.real > 0])
    s_z1 = _response(Acl, Bcl, Ccl, Dcl, np.array([complex(z1)]))[0]
    pj = math.pi * (math.log(abs(s_z1)) + sum(
        math.log(abs((np.conj(qi) + z1) / (qi - z1))) for qi in q))
    return LoopFL(status="stable", lhs=lhs, tolerance=est + head + tail, poisson_jensen=pj,
                  rhp_zeros_of_S=q, **base)


def disc_kernel(zeta: float, theta: np.ndarray) -> np.ndarray:
    """The Poisson kernel of the exterior of the unit disc at a real ζ > 1."""
    return (zeta**2 - 1) / (zeta**2 - 2 * zeta * np.cos(theta) + 1)


def sampled_zero(Ad, Bd) -> float | None:
    """The real zero of the sampled G1 outside the unit circle (the image of z1)."""
    import control

    zs = np.asarray(control.ss(Ad, Bd, np.eye(4)[:1], 0, True).zeros(), complex)
    real = [z.real for z in zs if abs(z.imag) <= 1e-9 * abs(z) and z.real > 1]
    return max(real) if real else None


def discrete_fl(controller: str, source: str, Ad, Bd, K, Ts: float, z1: float,
                rhs_eq10: float | None, points: int = POINTS) -> LoopFL:
    """The sampled counterpart of eq. (10) (module docstring); K discrete, u = K y."""
    Acl, Bcl, Ccl, Dcl = sensitivity_ss(Ad, Bd, *K)
    lam = np.linalg.eigvals(Acl)
    margin = float(1 - np.abs(lam).max())
    wmax = math.pi / Ts
    base = dict(controller=controller, source=source, loop="discrete", sample_period_s=Ts,
                z1=z1, rhs_eq10=rhs_eq10, stability_margin=margin,
                grid=(OMEGA_MIN, wmax, points))
    zeta = sampled_zero(Ad, Bd)
    pis = [p for p in np.linalg.eigvals(Ad) if abs(p) > 1]
    rhs = None if zeta is None or not pis else math.pi * sum(
        math.log(abs((1 - np.conj(p) * zeta) / (zeta - p))) for p in pis)
    base["rhs"] = rhs
    if margin <= 0:
        return LoopFL(status="unstable", reason="closed-loop eigenvalue on or outside the "
                      "unit circle", **base)
    if zeta is None:
        return LoopFL(status="not_evaluated", reason="the sampled G1 has no real zero "
                      "outside the unit circle", **base)
    w = np.logspace(math.log10(OMEGA_MIN), math.log10(wmax), points)
    logS = np.log(np.abs(_response(Acl, Bcl, Ccl, Dcl, np.exp(1j * w * Ts))))
    kern = disc_kernel(zeta, w * Ts) * Ts
    lhs, est = _trapz_with_estimate(logS * kern, w)
    head = w[0] * kern[0] * (abs(logS[0]) + 2)
    zeros = np.linalg.eigvals(Acl - Bcl @ Ccl / Dcl[0, 0])
    q = zeros[np.abs(zeros) > 1]
    s_zeta = _response(Acl, Bcl, Ccl, Dcl, np.array([complex(zeta)]))[0]
    pj = math.pi * (math.log(abs(s_zeta)) + sum(
        math.log(abs((1 - np.conj(qi) * zeta) / (zeta - qi))) for qi in q))
    # reported as s-plane points, log(q)/T, so they read like the continuous loop's
    return LoopFL(status="stable", lhs=lhs, tolerance=est + head, poisson_jensen=pj,
                  rhp_zeros_of_S=np.sort_complex(np.log(q.astype(complex)) / Ts), **base)


# ---------------------------------------------------------------- the two controllers


def _rel(path: Path) -> str:
    from controllers.mu import REPO

    try:
        return str(path.resolve().relative_to(REPO))
    except ValueError:
        return str(path)


def mu_loop(path: str | Path, theta1o: float, A, B, z1: float, rhs: float | None) -> LoopFL:
    """The μ controller file (continuous). InputError (exit 2) for a bad file."""
    from controllers import mu

    f = mu.load(path)
    src = _rel(Path(path))
    if abs(f.theta1o - theta1o) > 1e-6:
        return LoopFL("mu", src, "continuous", None, "not_evaluated",
                      reason=f"designed for theta1o = {math.degrees(f.theta1o):.6g} deg",
                      z1=z1, rhs=rhs, rhs_eq10=rhs)
    return continuous_fl("mu", src, A, B, (f.A, f.B, f.C, f.D), z1, rhs)


def lqr_controller(d) -> tuple[np.ndarray, ...]:
    """The LQR + current-estimator controller (controllers/lqr.py) as x̄⁺ = Ak x̄ + Bk y,
    u = Ck x̄ + Dk y (y = θ − θo, u = τ − Teq): the per-step formulas of LqrController."""
    from controllers.lqr import C_MEAS

    FM = np.hstack([np.eye(4) - d.M @ C_MEAS, d.M])
    Kw = -d.K[:1] @ FM
    Hw = d.Ad @ FM + d.Bd @ Kw
    return Hw[:, :4], Hw[:, 4:], Kw[:, :4], Kw[:, 4:]


def lqr_loop(theta1o: float, params: dict[str, float], A, B, z1: float,
             rhs: float | None, Ts: float = LQR_PERIOD_S) -> LoopFL:
    from controllers import lqr
    from plant_models.leg.linear import zoh

    d = lqr.design(theta1o, Ts, lqr.LqrConfig(), params)
    Ad, Bd = zoh(np.asarray(A), np.asarray(B), Ts)
    return discrete_fl("lqr", "controllers/lqr.py (default LqrConfig)",
                       Ad, Bd, lqr_controller(d), Ts, z1, rhs)


def closed_loop_fl(theta1o: float, params: dict[str, float], A, B, G1,
                   controller_file: str | Path | None) -> list[LoopFL]:
    """One entry per controller: the μ file (if given), then the default LQR design."""
    if G1.rhp_zero is None:
        return []
    z1, rhs = G1.rhp_zero, G1.fl_integral_rhs
    out = []
    if controller_file is not None:
        out.append(mu_loop(controller_file, theta1o, A, B, z1, rhs))
    out.append(lqr_loop(theta1o, params, A, B, z1, rhs))
    return out
