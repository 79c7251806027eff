"""D-K design of the robust leg controller: the ±x % box as real blocks, integral action on θ1.

``design(spread, ...)`` builds ``mu_robust_plant.robust_plant`` (Fig. 3 with the 14 real scalar
rows of the box instead of the paper's Δ2, and the integrator x_I = ∫θ1 as a measured, weighted
plant state), then D-K iteration: every block gets its own D-scale (the real scalars treated as
complex in the K step: an H∞ problem needs complex scalings), the H∞ step is SLICOT SB10AD with
three measurements (``hinf_step3``; ``mu_dk.hinf_step`` is for Fig. 3's two), then balanced
truncation. ``RobustResult`` holds the controller K(s) on [y1, y2, ∫y1] and its analysis;
``evaluate`` computes the bounds the design is judged by (``controllers/README.md``):

- μ upper bound, all blocks complex (``mu_bounds.mu_upper``: diagonal D) — what D-K minimises;
- the mixed real/complex upper bound (``mu_mixed.mixed_mu_upper``: D-G scales; Δ1 and the
  performance block complex, the 14 parametric rows real) on the same closed loop;
- robust stability lower bound: the vertex of the box whose loop goes unstable at the least
  scale α* (``critical_scale``; first-order LFT and the exact leg), μ_RS ≥ 1/α*.

Run: ``testbench synth leg-mu --robust --box PCT`` (``controllers/mu_cli.py``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import control
import numpy as np

from plant_models.leg import derive

from .mu_bounds import freqresp, mu_lower, mu_upper
from .mu_dk import Iteration, MuAnalysis, _diag_ss, _fit_all
from .mu_mixed import mixed_mu_upper, pad_square
from .mu_plant import LegPlant, leg_plant
from .mu_reduce import residualize_fast
from .mu_robust_plant import (N_CON, N_MEAS, N_PERF_IN, N_PERF_OUT, IntegralWeight, blocks,
                              box_factors, robust_plant)
from .mu_weights import Weights


# SB10AD's γ starts, climbed while a start is rejected: far fewer bisection halvings than
# control.hinfsyn's 1e100 (the robust design file was made with this ladder; the nominal
# design's mu_dk.hinf_step reproduces hinfsyn's digits exactly instead)
GAMMA_LADDER = (1e3, 1e6, 1e12, 1e100)


def hinf_step3(P: control.StateSpace) -> tuple[control.StateSpace, float]:
    """γ-optimal H∞ controller (SB10AD) of P with N_MEAS = 3 measurements, N_CON = 1 control,
    from the starts of ``GAMMA_LADDER``."""
    from slycot import sb10ad

    A, B, C, D = (np.asarray(m, float) for m in (P.A, P.B, P.C, P.D))
    err = None
    for g0 in GAMMA_LADDER:
        try:
            out = sb10ad(A.shape[0], B.shape[1], C.shape[0], N_CON, N_MEAS, g0, A, B, C, D)
        except Exception as e:  # noqa: BLE001  (slycot: γ not admissible, or a failure)
            err = e
            continue
        return control.ss(out[1], out[2], out[3], out[4]), float(out[0])
    raise err


def scaled(P: control.StateSpace, dtf: list, blk) -> control.StateSpace:
    """diag(D(s), I) P diag(D(s), I)⁻¹ with one fitted d(s) per scalar block (all but the last)."""
    one = control.tf([1.0], [1.0])
    left, right = [], []
    for (rows, cols), d in zip(blk[:-1], dtf):
        left += [d] * rows
        right += [1 / d] * cols
    left += [one] * (blk[-1][0] + N_MEAS)
    right += [one] * (blk[-1][1] + N_CON)
    return control.minreal(_diag_ss(left), verbose=False) * P * control.minreal(
        _diag_ss(right), verbose=False)


def analyze(P, K, omega, blk, lower: bool = False) -> MuAnalysis:
    cl = P.lft(K, nu=N_CON, ny=N_MEAS)
    stable = bool(np.all(np.linalg.eigvals(cl.A).real < 0))
    Mw = freqresp(cl, omega)
    up, ds = mu_upper(Mw, blk)
    lo = mu_lower(Mw, blk) if lower else np.zeros_like(up)
    return MuAnalysis(omega, up, lo, ds, stable)


@dataclass
class RobustResult:
    K: control.StateSpace
    K_full: control.StateSpace
    analysis: MuAnalysis
    iterations: list[Iteration]
    P: control.StateSpace
    leg: LegPlant
    weights: Weights
    integral: IntegralWeight
    spread: float
    repetition: list[int]
    omega: np.ndarray
    reductions: list[dict] = field(default_factory=list)


def design(spread: float, weights: Weights, integral: IntegralWeight = IntegralWeight(),
           omega: np.ndarray | None = None, n_iter: int = 3, max_d_order: int = 2,
           fit_tol: float = 0.15, theta1o: float = math.pi / 2, params: dict | None = None,
           progress=None, perf_scale: float = 1.0) -> RobustResult:
    """D-K iteration (keeps the controller of least complex-μ upper bound), then reduction."""
    omega = np.logspace(-3, 4, 60) if omega is None else omega
    tick = progress or (lambda *_: None)
    leg = leg_plant(theta1o, params)
    facs, reps = box_factors(theta1o, spread, params)
    blk = blocks(sum(reps))
    P = robust_plant(leg, weights, facs, integral, perf_scale)
    K, gam = hinf_step3(P)
    tick("K0")
    an = analyze(P, K, omega, blk)
    tick(f"μ {an.peak:.3f}")
    its = [Iteration(gam, an.peak, 0.0, K.nstates, float(omega[np.argmax(an.upper)]))]
    best = (an.peak, K, an)
    for _ in range(n_iter):
        dtf, dord = _fit_all(omega, an, max_d_order, fit_tol)
        try:
            K, gam = hinf_step3(scaled(P, dtf, blk))
        except Exception:  # noqa: BLE001  (slycot: no γ for this scaling) -> stop
            break
        tick("K")
        an = analyze(P, K, omega, blk)
        tick(f"μ {an.peak:.3f}")
        its.append(Iteration(gam, an.peak, 0.0, K.nstates, float(omega[np.argmax(an.upper)]),
                             dord))
        if an.peak < best[0]:
            best = (an.peak, K, an)
    res = RobustResult(best[1], best[1], best[2], its, P, leg, weights, integral, spread, reps,
                       omega)
    return reduce(res, tick)


def reduce(res: RobustResult, tick=None, tol: float = 1.01) -> RobustResult:
    """Balanced truncation, fast modes residualised: the smallest order whose loop is stable
    with complex μ ≤ tol × the full controller's (bisection on the order)."""
    tick = tick or (lambda *_: None)
    K = res.K_full
    limit = tol * res.analysis.peak
    blk = blocks(sum(res.repetition))
    cache: dict[int, tuple] = {}

    def ok(order: int) -> bool:
        if order not in cache:
            try:
                Kr = residualize_fast(control.balred(K, order, method="truncate"))
                an = analyze(res.P, Kr, res.omega, blk)
            except Exception:  # noqa: BLE001  (AB09MD can fail on a near-unstable split)
                Kr, an = None, None
            cache[order] = (Kr, an)
            res.reductions.append({"order": order, "states": Kr.nstates if Kr else None,
                                   "mu_upper": an.peak if an else math.inf})
            tick(f"reduce {order}")
        an = cache[order][1]
        return an is not None and an.peak <= limit

    n_unstable = int(np.sum(np.linalg.eigvals(K.A).real >= 0))
    lo, hi = max(n_unstable, 1), K.nstates
    while lo < hi:
        mid = (lo + hi) // 2
        if ok(mid):
            hi = mid
        else:
            lo = mid + 1
    if hi in cache:
        res.K, res.analysis = cache[hi]
    return res


# ------------------------------------------------------------------ evaluation
def loop_matrices(K: control.StateSpace, theta1o: float, A: np.ndarray, B: np.ndarray):
    """A of the loop: leg (A, B) + integrator x_I' = θ1 + K on [θ1, θ2, x_I] (positive
    feedback u = C xk + D y), state [x (4), x_I, xk]."""
    Ak, Bk, Ck, Dk = (np.atleast_2d(np.asarray(m, float)) for m in (K.A, K.B, K.C, K.D))
    Cy = np.zeros((3, 5))
    Cy[0, 0] = Cy[1, 1] = Cy[2, 4] = 1.0
    Ap = np.zeros((5, 5))
    Ap[:4, :4] = A
    Ap[4, 0] = 1.0
    Bp = np.vstack([B, [[0.0]]])
    return np.block([[Ap + Bp @ Dk @ Cy, Bp @ Ck], [Bk @ Cy, Ak]])


def growth(K, theta1o, A, B) -> float:
    return float(np.max(np.linalg.eigvals(loop_matrices(K, theta1o, A, B)).real))


def critical_scale(K, theta1o: float, delta, spread: float, first_order: bool = True,
                   alpha_max: float = 8.0, steps: int = 40) -> float:
    """Least α ≤ alpha_max with the loop unstable at δ = α·delta (inf if none): a grid of
    ``steps``, then bisection. first_order: [A B] of the LFT; else the leg linearised at p(αδ)."""
    from . import mu_box as mp

    A0, B0, _ = derive.linearize(theta1o)
    Ns = mp.derivatives(theta1o, spread) if first_order else None

    def unstable(a: float) -> bool:
        if Ns is not None:
            AB = np.hstack([A0, B0]) + sum(a * d * N for d, N in zip(delta, Ns))
        else:
            p = {k: derive.PARAMS[k] * (1 + spread * a * d) for k, d in zip(mp.BOX, delta)}
            try:
                AB = np.hstack(derive.linearize(theta1o, p)[:2])
            except ValueError:
                return True
        return growth(K, theta1o, AB[:, :4], AB[:, 4:]) >= 0

    return mp.first_unstable(unstable, alpha_max, steps)


def crossing_omega(K, theta1o: float, delta, spread: float, alpha: float) -> float:
    """|Im λ| of the loop's rightmost eigenvalue at δ = α·delta (first-order LFT): the
    frequency where that vertex's loop crosses, the one a grid of the mixed bound must hold
    (real-parameter μ peaks there and can be far smaller beside it)."""
    from . import mu_box as mp

    A0, B0, _ = derive.linearize(theta1o)
    AB = np.hstack([A0, B0]) + sum(alpha * d * N for d, N in
                                   zip(delta, mp.derivatives(theta1o, spread)))
    lam = np.linalg.eigvals(loop_matrices(K, theta1o, AB[:, :4], AB[:, 4:]))
    return float(abs(lam[np.argmax(lam.real)].imag))


def corners(K, theta1o: float, spread: float) -> dict:
    """The 2⁹ vertices of the box on the exact leg (linearised at p(δ)): how many loops are
    stable, the worst growth rate, and the robust-stability lower bound 1/α* of the worst
    vertex (first-order LFT and exact leg)."""
    from . import mu_box as mp

    worst, rates = None, []
    for v in itertools.product((-1.0, 1.0), repeat=len(mp.BOX)):
        p = {k: derive.PARAMS[k] * (1 + spread * d) for k, d in zip(mp.BOX, v)}
        A, B, _ = derive.linearize(theta1o, p)
        r = growth(K, theta1o, A, B)
        rates.append(r)
        if worst is None or r > worst[0]:
            worst = (r, v)
    best = (math.inf, None)
    for v in itertools.product((-1.0, 1.0), repeat=len(mp.BOX)):
        a = critical_scale(K, theta1o, np.array(v), spread, True,
                           alpha_max=best[0] if math.isfinite(best[0]) else 8.0)
        if a < best[0]:
            best = (a, v)
    exact = (critical_scale(K, theta1o, np.array(best[1]), spread, False)
             if best[1] is not None else math.inf)
    return {"vertices": len(rates), "stable": int(np.sum(np.array(rates) < 0)),
            "worst_growth_rad_s": worst[0], "worst_growth_vertex": list(worst[1]),
            "mu_rs_lower_first_order": 1 / best[0] if math.isfinite(best[0]) else 0.0,
            "crossing_omega": (crossing_omega(K, theta1o, np.array(best[1]), spread, best[0])
                               if best[1] is not None else None),
            "mu_rs_lower_vertex": list(best[1]) if best[1] is not None else None,
            "mu_rs_lower_exact_leg": 1 / exact if math.isfinite(exact) else 0.0}


def mixed_bounds(res: RobustResult, omega: np.ndarray, progress=None) -> dict:
    """Per frequency: the complex upper bound and the mixed one (D-G, the 14 parametric rows
    real, Δ1 and performance complex; performance padded square, ``mu_mixed.pad_square``), for
    robust performance (all blocks) and robust stability (Δ1 and the reals only)."""
    tick = progress or (lambda *_: None)
    npar = sum(res.repetition)
    cl = res.P.lft(res.K, nu=N_CON, ny=N_MEAS)
    Mw = freqresp(cl, omega)
    n = max(N_PERF_OUT, N_PERF_IN)
    kinds_rp = [("c", 1)] + [("r", 1)] * npar + [("c", n)]
    kinds_rs = [("c", 1)] + [("r", 1)] * npar
    out = {"omega": omega.tolist(), "rp_complex": [], "rp_mixed": [], "rs_complex": [],
           "rs_mixed": []}
    xr = xs = None
    for M in Mw:
        Mp = pad_square(M, N_PERF_OUT, N_PERF_IN)
        c, xc = mixed_mu_upper(Mp, kinds_rp, real_as_complex=True)
        m, xr = mixed_mu_upper(Mp, kinds_rp, x0=np.concatenate([xc, np.zeros(npar)])
                               if xr is None else xr)
        Ms = M[:1 + npar, :1 + npar]
        cs, xcs = mixed_mu_upper(Ms, kinds_rs, real_as_complex=True)
        ms, xs = mixed_mu_upper(Ms, kinds_rs, x0=np.concatenate([xcs, np.zeros(npar)])
                                if xs is None else xs)
        for k, v in (("rp_complex", c), ("rp_mixed", min(m, c)), ("rs_complex", cs),
                     ("rs_mixed", min(ms, cs))):
            out[k].append(v)
        tick("mixed")
    for k in ("rp_complex", "rp_mixed", "rs_complex", "rs_mixed"):
        out[k + "_peak"] = float(max(out[k]))
    return out


def _tuples(v):
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


def weights_of(doc: dict) -> Weights:
    """The Weights recorded in a controller file's ``weights`` table (``Weights.to_json``)."""
    return Weights(**{k: _tuples(v) for k, v in doc.items() if k in Weights.__dataclass_fields__})
