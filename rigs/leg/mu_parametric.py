"""The leg's real parametric uncertainty as an LFT, and robust stability of a μ loop over a box.

The ±x % box on the leg's physical parameters (p = p₀ (1 + x δ), δ ∈ [−1, 1]⁹, the Monte
Carlo's ``montecarlo.PHYSICAL``) moves A and B of the linearised leg (``derive.linearize`` at
the leg's own equilibrium, θ1 = θ1o). To first order in δ,

    [A B](δ) ≈ [A₀ B₀] + Σᵢ δᵢ Nᵢ,   Nᵢ = ∂[A B]/∂δᵢ (central differences of the linearisation),

and each Nᵢ (4×5, nonzero in rows 3–4 only) is factored by its SVD, Nᵢ = Uᵢ Vᵢᵀ with rank rᵢ
(singular values above 1e-9 of the largest): δᵢ Nᵢ = Uᵢ (δᵢ I_rᵢ) Vᵢᵀ, so parameter i is a real
scalar block repeated rᵢ times (``factors``). Closed with a controller K (positive feedback
u = C xk + D y, y = (θ1, θ2) − θo), the loop seen by Δ = diag(δᵢ I_rᵢ) is M(s) (``loop_m``):
robustly stable over the box (first-order model) iff μ_Δ(M(jω)) < 1 for every ω.

What is computed (``robust_stability``):
- μ upper bound, mixed (``mu_mixed.mixed_mu_upper``: D-G scales; the repeated blocks as
  independent real scalars, valid and possibly conservative), and the same with the reals
  treated as complex (G = 0): an upper bound too, larger or equal;
- μ lower bound: 1/α* for the vertex δ of the box whose loop first goes unstable at the
  smallest scale α* (bisection on α per vertex, all 2⁹ vertices): a destabilising real δ of
  size α* exists, so μ ≥ 1/α*. Computed on the first-order model and on the exact family
  (the leg linearised at p(α δ)), which is what the Monte Carlo samples.
The largest box the loop provably holds (first-order model) is ±x/μ_upper.

Run ``python -m rigs.leg.mu_parametric [--controller FILE] [--spread 0.05]`` for the numbers
(JSON on stdout).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from controllers.mu_box import BOX, _ab, derivatives, factors, first_unstable  # noqa: F401
from controllers.mu_mixed import mixed_mu_upper, mixed_mu_upper_grid
from plant_models.leg import derive

def loop_m(K: tuple, theta1o: float, facs, params: dict | None = None):
    """(Acl, Bw, Cz): the loop of leg + K, input w (Σ rᵢ) into the plant, output z = Vᵀ[x; u]."""
    Ak, Bk, Ck, Dk = (np.atleast_2d(np.asarray(m, float)) for m in K)
    A, B, _ = derive.linearize(theta1o, params)
    Cp = np.eye(2, 4)
    U = np.hstack([u for u, _ in facs])
    V = np.hstack([v for _, v in facs])
    Acl = np.block([[A + B @ Dk @ Cp, B @ Ck], [Bk @ Cp, Ak]])
    Bw = np.vstack([U, np.zeros((Ak.shape[0], U.shape[1]))])
    Cz = V[:4].T @ np.hstack([np.eye(4), np.zeros((4, Ak.shape[0]))]) + V[4:].T @ np.hstack(
        [Dk @ Cp, Ck])
    return Acl, Bw, Cz


def response(Acl, Bw, Cz, omega: np.ndarray) -> np.ndarray:
    n = Acl.shape[0]
    X = np.linalg.solve(1j * omega[:, None, None] * np.eye(n) - Acl,
                        np.broadcast_to(Bw.astype(complex), (len(omega), *Bw.shape)))
    return Cz @ X


def _growth(K: tuple, A: np.ndarray, B: np.ndarray) -> float:
    Ak, Bk, Ck, Dk = (np.atleast_2d(np.asarray(m, float)) for m in K)
    Cp = np.eye(2, 4)
    Acl = np.block([[A + B @ Dk @ Cp, B @ Ck], [Bk @ Cp, Ak]])
    return float(np.max(np.linalg.eigvals(Acl).real))


def critical_scale(K: tuple, theta1o: float, delta: np.ndarray, spread: float,
                   Ns: list[np.ndarray] | None = None, alpha_max: float = 8.0,
                   steps: int = 40) -> float:
    """Least α ≤ alpha_max at which the loop with δ scaled to α·delta is unstable (inf if none
    on a grid of 40 then bisected). Ns given: the first-order model; None: the exact leg."""
    base = derive.PARAMS
    A0, B0, _ = derive.linearize(math.pi / 2 if theta1o is None else theta1o)

    def unstable(a: float) -> bool:
        if Ns is not None:
            AB = np.hstack([A0, B0]) + sum(a * d * N for d, N in zip(delta, Ns))
        else:
            p = {k: base[k] * (1 + spread * a * d) for k, d in zip(BOX, delta)}
            try:
                AB = _ab(theta1o, p)
            except ValueError:
                return True
        return _growth(K, AB[:, :4], AB[:, 4:]) >= 0

    return first_unstable(unstable, alpha_max, steps)


def robust_stability(K: tuple, theta1o: float = math.pi / 2, spread: float = 0.05,
                     omega: np.ndarray | None = None) -> dict:
    """The numbers of the module docstring for controller K = (A, B, C, D) over ±spread."""
    omega = np.logspace(-3, 4, 120) if omega is None else omega
    Ns = derivatives(theta1o, spread)
    facs = factors(Ns)
    reps = [u.shape[1] for u, _ in facs]
    Acl, Bw, Cz = loop_m(K, theta1o, facs)
    nominal_stable = bool(np.max(np.linalg.eigvals(Acl).real) < 0)
    Mw = response(Acl, Bw, Cz, omega)
    kinds = [("r", 1)] * sum(reps)
    up_mixed = mixed_mu_upper_grid(Mw, kinds, fixed_last=False)
    up_cplx = mixed_mu_upper_grid(Mw, kinds, real_as_complex=True, fixed_last=False)
    best = (math.inf, None)
    for v in itertools.product((-1.0, 1.0), repeat=len(BOX)):
        a = critical_scale(K, theta1o, np.array(v), spread, Ns, alpha_max=best[0]
                           if math.isfinite(best[0]) else 8.0)
        if a < best[0]:
            best = (a, v)
    exact = (critical_scale(K, theta1o, np.array(best[1]), spread, None)
             if best[1] is not None else math.inf)
    return {"spread": spread, "repetition": dict(zip(BOX, reps)),
            "nominal_stable": nominal_stable,
            "mu_upper_mixed": float(up_mixed.max()),
            "omega_peak_mixed": float(omega[np.argmax(up_mixed)]),
            "mu_upper_real_as_complex": float(up_cplx.max()),
            "mu_lower_vertex_first_order": 1 / best[0] if math.isfinite(best[0]) else 0.0,
            "worst_vertex": list(best[1]) if best[1] is not None else None,
            "mu_lower_vertex_exact_leg": 1 / exact if math.isfinite(exact) else 0.0,
            "largest_box_guaranteed_pct": 100 * spread / float(up_mixed.max())}


def bounds_at(K: tuple, theta1o: float, spread: float, omegas) -> list[dict]:
    """Complex and mixed upper bounds at single frequencies (the mixed one warm-started from
    the complex one's D scales, ĝ = 0)."""
    facs = factors(derivatives(theta1o, spread))
    Acl, Bw, Cz = loop_m(K, theta1o, facs)
    kinds = [("r", 1)] * Bw.shape[1]
    out = []
    for w in omegas:
        M = response(Acl, Bw, Cz, np.array([float(w)]))[0]
        c, xc = mixed_mu_upper(M, kinds, real_as_complex=True, fixed_last=False)
        m, _ = mixed_mu_upper(M, kinds, x0=np.concatenate([xc, np.zeros(len(kinds))]),
                              fixed_last=False)
        out.append({"omega": float(w), "mu_upper_real_as_complex": c, "mu_upper_mixed": m})
    return out


def main(argv: list[str] | None = None) -> int:
    import argparse
    import json

    from controllers import mu

    ap = argparse.ArgumentParser(description="robust stability of a μ design over the ±x % box")
    ap.add_argument("--controller", default=str(mu.DEFAULT_FILE))
    ap.add_argument("--spread", type=float, default=0.05)
    ap.add_argument("--points", type=int, default=120)
    ap.add_argument("--at", type=float, nargs="+", metavar="W",
                    help="only the complex and mixed upper bounds at these frequencies (rad/s)")
    a = ap.parse_args(argv)
    f = mu.load(a.controller)
    if a.at:
        print(json.dumps(bounds_at((f.A, f.B, f.C, f.D), f.theta1o, a.spread, a.at)))
        return 0
    out = robust_stability((f.A, f.B, f.C, f.D), f.theta1o, a.spread,
                           np.logspace(-3, 4, a.points))
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
