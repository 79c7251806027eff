"""μ-synthesis of the leg controller (paper §4–5, Fig. 3): interconnection, μ bounds, D-K iteration.

Our own code on python-control + slycot (``control.hinfsyn`` -> SLICOT SB10AD for each K step,
``control.balred`` -> AB09MD for the reduction). Why not ``dkpy``: 0.1.x, "no API stability
until 1.0", and its μ upper bound and H∞ step are LMIs through cvxpy (+ a conic solver), a
heavy dependency for a three-block problem whose D-scales are two positive scalars per
frequency; the bounds below are ~100 lines and testable on their own.

Generalised plant (inputs -> outputs, in this order; ``BLOCKS`` is the partition):

    inputs  w = [wΔ1 (1), wΔ2 (2), d1, d2, n1, n2],  u (knee torque deviation, N·m)
    outputs z = [zΔ1 (1), zΔ2 (2), e1, e2, u_pen, u̇_pen, θ̇2_pen],  y = [θ1, θ2] + W7 n

- Δ1, actuator: u_act = u + wΔ1, zΔ1 = Wp1 u (multiplicative input uncertainty).
- Δ2, the 4 % on A(3,1), A(3,2), A(4,1), A(4,2): δẍ = Wp2 Δ2 Wp3 [x1; x2] with Δ2 =
  diag(δ31, δ32, δ41, δ42), four scalar complex blocks; Wp3 as printed selects [x1, x2, x1, x2]
  (absolute 0.04 s⁻² per entry), or with ``Weights.Wp2_relative`` is scaled by the A entries.
- d -> W3 -> E (= h⁻¹ I, W4 corrected, README E9) -> torques on the links.
- e = W6 θ (regulation error), u_pen = W1 u, u̇_pen = W2 u, θ̇2_pen = W5 θ̇2.

Block structure of M = F_l(P, K) (rows z, columns w): Δ1 1×1, four 1×1 for Δ2, Δperf 4×5
(all complex). μ upper bound: min over positive scalars d1..d5 (performance block d = 1) of
σ̄(D M D⁻¹) (exact for ≤ 3 full blocks, Doyle 1982; here the lower bound shows the gap). Lower bound: ρ(M Δ) for the Δ of the power
iteration (Packard–Doyle), each a valid lower bound since σ̄(Δ) = 1 and Δ has the structure.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, replace

import control
import numpy as np
from scipy.optimize import least_squares, minimize

from plant_models.leg import derive

#: partition of M: (rows = z dims, columns = w dims) per block; the last is performance
BLOCKS = ((1, 1), (1, 1), (1, 1), (1, 1), (1, 1), (5, 4))
WD2 = ["wd31", "wd32", "wd41", "wd42"]  # one scalar δ per uncertain entry A(i, j)
ZD2 = ["zd31", "zd32", "zd41", "zd42"]
N_MEAS, N_CON = 2, 1


# ------------------------------------------------------------------- weights
Tf = tuple[tuple[float, ...], tuple[float, ...]]  # (numerator, denominator), descending powers


@dataclass(frozen=True)
class Weights:
    """The §5 weights. SISO weights as (num, den); W3, W6 diagonal lists; W7 constants."""

    W1: Tf = ((4.0, 14.6), (1.0, 194.0))
    W2: Tf = ((5.0, 0.0), (1.0, 5.0))
    Wp1: Tf = ((5.0, 74.0), (1.0, 1472.0))
    W5: Tf = ((5.0, 63.2), (1.0, 253.0))
    W3: tuple[Tf, Tf] = (((0.001, 5.0), (50.0, 1.0)), ((0.001, 0.5), (10.0, 1.0)))
    W6: tuple[Tf, Tf] = (((0.5, 8.66), (1.0, 0.11)), ((0.5, 0.867), (1.0, 0.043)))
    W7: tuple[float, float] = (0.000125, 0.000025)
    Wp2: float = 0.04  # uncertainty level on A(3,1), A(3,2), A(4,1), A(4,2)
    #: False: the printed Wp2, Wp3 (δA(i,j) = 0.04 δ, absolute, s⁻²); True: the text's "4 %
    #: multiplicative" (δA(i,j) = 0.04 A(i,j) δ). controllers/README.md: why printed.
    Wp2_relative: bool = False

    def to_json(self) -> dict:
        return {k: _lists(getattr(self, k)) for k in self.__dataclass_fields__}


def _lists(v):
    return [_lists(x) for x in v] if isinstance(v, tuple) else v


PRINTED = Weights()
#: the one change that makes μ < 1 possible, from the text of §5 (see controllers/README.md):
#: "W3 was chosen such that at low frequencies the system could reject a disturbance torque of
#: 0.5Nm on both links" — the printed link-1 DC gain is 5 (ten times that)
TEXT_W3 = (((0.001, 0.5), (100.0, 1.0)), ((0.001, 0.5), (100.0, 1.0)))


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


@dataclass(frozen=True)
class LegPlant:
    theta1o: float
    theta2o: float
    teq: float
    A: np.ndarray
    B: np.ndarray
    E: np.ndarray


def leg_plant(theta1o: float = math.pi / 2, params: dict | None = None) -> LegPlant:
    th2o, teq = derive.equilibrium(theta1o, params)
    A, B, E = derive.linearize(theta1o, params)
    return LegPlant(theta1o, th2o, teq, A, B, E)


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


# -------------------------------------------------------------- frequency tools
def freqresp(sys: control.StateSpace, omega: np.ndarray) -> np.ndarray:
    """(n_ω, p, m) complex response C (jωI − A)⁻¹ B + D, one batched solve."""
    A, B, C, D = (np.asarray(m, float) for m in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0]
    if n == 0:
        return np.broadcast_to(D.astype(complex), (len(omega), *D.shape)).copy()
    lhs = 1j * omega[:, None, None] * np.eye(n) - A
    X = np.linalg.solve(lhs, np.broadcast_to(B.astype(complex), (len(omega), *B.shape)))
    return C @ X + D


def _splits(blocks=BLOCKS):
    r = np.cumsum([0] + [b[0] for b in blocks])
    c = np.cumsum([0] + [b[1] for b in blocks])
    return r, c


def _scaled_norm(logd: np.ndarray, M: np.ndarray, blocks=BLOCKS) -> tuple[float, np.ndarray]:
    """σ̄(D M D⁻¹) and its gradient in log d. With N = D M D⁻¹ = σ u vᴴ + …, ∂N/∂x_i =
    E_i N − N E_i (E_i: the rows/columns of block i), so ∂σ/∂x_i = σ (‖u_i‖² − ‖v_i‖²)."""
    r, c = _splits(blocks)
    dl = np.ones(r[-1])
    dr = np.ones(c[-1])
    for i, x in enumerate(logd):  # the last (performance) block keeps d = 1
        dl[r[i]:r[i + 1]] = math.exp(x)
        dr[c[i]:c[i + 1]] = math.exp(x)
    U, S, Vh = np.linalg.svd(dl[:, None] * M / dr[None, :])
    u2, v2 = np.abs(U[:, 0]) ** 2, np.abs(Vh[0]) ** 2
    grad = np.array([S[0] * (u2[r[i]:r[i + 1]].sum() - v2[c[i]:c[i + 1]].sum())
                     for i in range(len(logd))])
    return float(S[0]), grad


def mu_upper(Mw: np.ndarray, blocks=BLOCKS) -> tuple[np.ndarray, np.ndarray]:
    """Upper bound per frequency and the optimal D-scales (n_ω, n_blocks − 1), d > 0.

    σ̄(D M D⁻¹) is convex in log d (Sezginer–Overton); BFGS with the analytic gradient, from the
    previous frequency's scales and from d = 1, the better one kept. (Nelder–Mead stalled at
    the low-frequency end, where the scales span many decades, leaving bounds 5 % high.)"""
    nd = len(blocks) - 1
    mu = np.empty(len(Mw))
    ds = np.empty((len(Mw), nd))
    x = np.zeros(nd)
    for k, M in enumerate(Mw):
        if nd == 0:  # one full block: μ = σ̄
            mu[k] = np.linalg.norm(M, 2)
            continue
        best = None
        for x0 in (x, np.zeros(nd)):
            res = minimize(_scaled_norm, x0, args=(M, blocks), jac=True, method="BFGS",
                           options={"gtol": 1e-9, "maxiter": 500})
            if best is None or res.fun < best.fun:
                best = res
        x = np.clip(best.x, -30, 30)
        mu[k], ds[k] = _scaled_norm(x, M, blocks)[0], np.exp(x)
    return mu, ds


def _block_delta(a: np.ndarray, wv: np.ndarray, blocks=BLOCKS) -> np.ndarray:
    """The structured Δ (columns × rows of M) with Δ_i = w_i a_iᴴ / (‖w_i‖‖a_i‖), σ̄(Δ) = 1."""
    r, c = _splits(blocks)
    Delta = np.zeros((c[-1], r[-1]), complex)
    for i in range(len(blocks)):
        ai, wi = a[r[i]:r[i + 1]], wv[c[i]:c[i + 1]]
        na, nw = np.linalg.norm(ai), np.linalg.norm(wi)
        if na > 1e-300 and nw > 1e-300:
            Delta[c[i]:c[i + 1], r[i]:r[i + 1]] = np.outer(wi, ai.conj()) / (na * nw)
    return Delta


def mu_lower_one(M: np.ndarray, blocks=BLOCKS, iters: int = 60, seed: int = 0) -> float:
    """Power iteration for complex full blocks; returns max ρ(MΔ) over its iterates."""
    rng = np.random.default_rng(seed)
    r, c = _splits(blocks)
    best = 0.0
    starts = [np.linalg.svd(M)[2][0].conj()] + [
        rng.standard_normal(c[-1]) + 1j * rng.standard_normal(c[-1]) for _ in range(2)]
    for b in starts:
        wv = M.conj().T @ (M @ b)
        for _ in range(iters):
            a = M @ b
            a /= np.linalg.norm(a) or 1.0
            z = np.empty_like(a)
            for i in range(len(blocks)):
                ai, wi = a[r[i]:r[i + 1]], wv[c[i]:c[i + 1]]
                z[r[i]:r[i + 1]] = ai * (np.linalg.norm(wi) / max(np.linalg.norm(ai), 1e-300))
            wv = M.conj().T @ z
            wv /= np.linalg.norm(wv) or 1.0
            for i in range(len(blocks)):
                ai, wi = a[r[i]:r[i + 1]], wv[c[i]:c[i + 1]]
                b[c[i]:c[i + 1]] = wi * (np.linalg.norm(ai) / max(np.linalg.norm(wi), 1e-300))
            rho = float(np.max(np.abs(np.linalg.eigvals(M @ _block_delta(a, wv, blocks)))))
            best = max(best, rho)
    return best


def mu_lower(Mw: np.ndarray, blocks=BLOCKS) -> np.ndarray:
    return np.array([mu_lower_one(M, blocks) for M in Mw])


# ------------------------------------------------------------------ D-scale fit
def fit_dscale(omega: np.ndarray, dmag: np.ndarray, order: int,
               weight: np.ndarray | None = None) -> control.TransferFunction:
    """k ∏(s + z_i)/(s + p_i) with z_i, p_i > 0 (stable, minimum phase) fitting |d(jω)| in log."""
    wt = np.ones_like(omega) if weight is None else weight
    ld = np.log(dmag)
    k0 = float(np.average(ld, weights=wt))
    if order == 0:
        return control.tf([math.exp(k0)], [1.0])
    lo, hi = math.log(omega[0]), math.log(omega[-1])

    def model(x):
        k, zs, ps = x[0], np.exp(x[1:1 + order]), np.exp(x[1 + order:])
        val = np.full_like(omega, k)
        for zi, pi in zip(zs, ps):
            val += 0.5 * (np.log(omega**2 + zi**2) - np.log(omega**2 + pi**2))
        return val

    best = None
    for shift in (-1.0, 0.0, 1.0):
        base = np.linspace(lo, hi, order + 2)[1:-1]
        x0 = np.concatenate([[k0], base + shift * 0.5, base - shift * 0.5])
        res = least_squares(lambda x: np.sqrt(wt) * (model(x) - ld), x0,
                            bounds=([-50] + [lo - 3] * 2 * order, [50] + [hi + 3] * 2 * order))
        if best is None or res.cost < best.cost:
            best = res
    x = best.x
    num, den = np.array([math.exp(x[0])]), np.array([1.0])
    for zi, pi in zip(np.exp(x[1:1 + order]), np.exp(x[1 + order:])):
        num, den = np.polymul(num, [1.0, zi]), np.polymul(den, [1.0, pi])
    return control.tf(num, den)


def _diag_ss(tfs: list) -> control.StateSpace:
    out = None
    for t in tfs:
        s = control.ss(t)
        out = s if out is None else control.append(out, s)
    return out


def scaled_plant(P: control.StateSpace, dtf: list) -> control.StateSpace:
    """diag(D(s), I_y) P diag(D(s), I_u)⁻¹ for the fitted scales dtf = [d1(s), d2(s)]."""
    one = control.tf([1.0], [1.0])
    left, right = [], []
    for (rows, cols), d in zip(BLOCKS[:-1], dtf):
        left += [d] * rows
        right += [1 / d] * cols
    left += [one] * (BLOCKS[-1][0] + N_MEAS)
    right += [one] * (BLOCKS[-1][1] + N_CON)
    return control.minreal(_diag_ss(left), verbose=False) * P * control.minreal(
        _diag_ss(right), verbose=False)


# ------------------------------------------------------------------ D-K iteration
@dataclass
class Iteration:
    gamma: float
    mu_upper: float
    mu_lower: float
    order: int
    omega_peak: float
    d_orders: tuple[int, ...] = ()

    def to_json(self) -> dict:
        return {"gamma": self.gamma, "mu_upper": self.mu_upper, "mu_lower": self.mu_lower,
                "order": self.order, "omega_peak": self.omega_peak,
                "d_orders": list(self.d_orders)}


@dataclass
class MuAnalysis:
    omega: np.ndarray
    upper: np.ndarray
    lower: np.ndarray
    dscales: np.ndarray
    stable: bool

    @property
    def peak(self) -> float:
        return float(self.upper.max()) if self.stable else math.inf

    @property
    def peak_lower(self) -> float:
        return float(self.lower.max()) if self.stable else math.inf


def closed_loop(P: control.StateSpace, K: control.StateSpace) -> control.StateSpace:
    return P.lft(K, nu=N_CON, ny=N_MEAS)


def analyze_mu(P: control.StateSpace, K: control.StateSpace, omega: np.ndarray,
               lower: bool = True) -> MuAnalysis:
    cl = closed_loop(P, K)
    stable = bool(np.all(np.linalg.eigvals(cl.A).real < 0))
    Mw = freqresp(cl, omega)
    up, ds = mu_upper(Mw)
    lo = mu_lower(Mw) if lower else np.zeros_like(up)
    return MuAnalysis(omega, up, lo, ds, stable)


@dataclass
class DkResult:
    K: control.StateSpace
    gamma_hinf: float
    iterations: list[Iteration]
    analysis: MuAnalysis
    omega: np.ndarray
    P: control.StateSpace
    leg: LegPlant
    weights: Weights
    K_reduced: control.StateSpace | None = None
    analysis_reduced: MuAnalysis | None = None
    reductions: list[dict] = field(default_factory=list)


def _fit_all(omega, an: MuAnalysis, max_order: int, tol: float) -> tuple[list, tuple[int, ...]]:
    """Fit each D-scale with the lowest order whose weighted rms log error is below tol."""
    wt = 0.1 + (an.upper / an.upper.max()) ** 2  # best near the peak, but everywhere
    fits, orders = [], []
    for j in range(an.dscales.shape[1]):
        d = an.dscales[:, j]
        for n in range(max_order + 1):
            t = fit_dscale(omega, d, n, wt)
            mag = np.abs(freqresp(control.ss(t), omega)[:, 0, 0])
            err = math.sqrt(np.average(np.log(mag / d) ** 2, weights=wt))
            if err < tol or n == max_order:
                break
        fits.append(t)
        orders.append(n)
    return fits, tuple(orders)


def dk_iteration(leg: LegPlant, weights: Weights = PRINTED, omega: np.ndarray | None = None,
                 n_iter: int = 4, max_d_order: int = 4, fit_tol: float = 0.1,
                 progress=None) -> DkResult:
    """D-K iteration; keeps the controller with the smallest μ upper bound."""
    omega = np.logspace(-3, 4, 120) if omega is None else omega
    P = generalized_plant(leg, weights)
    tick = progress or (lambda *_: None)
    K, _, gamma0, _ = control.hinfsyn(P, N_MEAS, N_CON)
    tick("K0")
    an = analyze_mu(P, K, omega)
    tick("mu0")
    its = [Iteration(float(gamma0), an.peak, an.peak_lower, K.nstates,
                     float(omega[np.argmax(an.upper)]))]
    best = (an.peak, K, an)
    for _ in range(n_iter):
        dtf, dord = _fit_all(omega, an, max_d_order, fit_tol)
        Ps = scaled_plant(P, dtf)
        try:
            K, _, gam, _ = control.hinfsyn(Ps, N_MEAS, N_CON)
        except Exception:  # noqa: BLE001  (slycot: no γ found for this scaling) -> stop
            break
        tick("K")
        an = analyze_mu(P, K, omega)
        tick("mu")
        its.append(Iteration(float(gam), an.peak, an.peak_lower, K.nstates,
                             float(omega[np.argmax(an.upper)]), dord))
        if an.peak < best[0]:
            best = (an.peak, K, an)
    return DkResult(best[1], float(gamma0), its, best[2], omega, P, leg, weights)


def _modal_cut(K: control.StateSpace, keep, method: str) -> control.StateSpace:
    """K without the modes for which ``keep(|λ|)`` is false: real Schur form with the kept
    modes first, then the others removed by ``control.modred`` (``"matchdc"``: residualised,
    DC gain kept; ``"truncate"``: dropped)."""
    from scipy.linalg import schur

    A = np.asarray(K.A, float)
    if A.size == 0:
        return K
    T, Z, n_keep = schur(A, output="real", sort=lambda re, im: keep(math.hypot(re, im)))
    if n_keep == A.shape[0]:
        return K
    Ks = control.ss(T, Z.T @ np.asarray(K.B), np.asarray(K.C) @ Z, K.D)
    return control.modred(Ks, list(range(n_keep, A.shape[0])), method=method)


def residualize_fast(K: control.StateSpace, wmax: float = 1e4) -> control.StateSpace:
    """Singular perturbation of the modes faster than wmax rad/s (H∞ controllers often carry a
    pole near −10⁶ rad/s that no sampled controller can realise: Tustin maps it next to z = −1):
    ẋ_fast = 0, DC gain kept."""
    return _modal_cut(K, lambda w: w < wmax, "matchdc")


def reduce(res: DkResult, mu_limit: float | None = None, progress=None,
           slow_tries: int = 4) -> DkResult:
    """Balanced truncation (unstable part kept, python-control/AB09MD), then the modes beyond
    10⁴ rad/s residualised: the smallest order whose closed loop is stable with μ upper bound
    ≤ mu_limit (default: 1, or 1.05 × the full controller's μ when that is already ≥ 1).
    Bisection on the order, assuming μ(order) falls with the order. Then the modes slower than
    SLOW_MODE_RAD_S are dropped (:func:`drop_slow_modes`) from that controller, or from one of
    the next ``slow_tries`` orders up, the first whose μ stays within the limit; if none does,
    the controller keeps them."""
    tick = progress or (lambda *_: None)
    K = res.K
    peak = res.analysis.peak
    limit = mu_limit if mu_limit is not None else (1.0 if peak < 1.0 else 1.05 * peak)
    n_unstable = int(np.sum(np.linalg.eigvals(K.A).real >= 0))
    cache: dict[tuple[int, bool], tuple] = {}

    def ok(order: int, drop: bool = False) -> bool:
        if (order, drop) not in cache:
            try:
                Kr = (K if order == K.nstates and not drop else
                      residualize_fast(control.balred(K, order, method="truncate")))
                if drop:
                    Kr = drop_slow_modes(Kr)
                an = (res.analysis if Kr is K
                      else analyze_mu(res.P, Kr, res.omega, lower=False))
            except Exception:  # noqa: BLE001  (AB09MD can fail on a near-unstable split)
                Kr, an = None, None
            cache[order, drop] = (Kr, an)
            res.reductions.append({"order": order, "slow_modes_dropped": drop,
                                   "states": Kr.nstates if Kr is not None else None,
                                   "mu_upper": an.peak if an else math.inf})
            tick(f"reduce {order}")
        an = cache[order, drop][1]
        return an is not None and an.peak <= limit

    lo, hi = max(n_unstable, 1), K.nstates  # ok(hi) holds by definition
    while lo < hi:
        mid = (lo + hi) // 2
        if ok(mid):
            hi = mid
        else:
            lo = mid + 1
    Kr = cache[hi, False][0] if (hi, False) in cache else K
    for order in range(hi, min(hi + slow_tries, K.nstates - 1) + 1):
        if ok(order, drop=True):
            Kr = cache[order, True][0]
            break
    if Kr is K:
        return replace(res, K_reduced=K, analysis_reduced=res.analysis)
    return replace(res, K_reduced=Kr, analysis_reduced=analyze_mu(res.P, Kr, res.omega))


#: controller modes slower than this are dropped after the reduction when μ allows it
SLOW_MODE_RAD_S = 0.02


def drop_slow_modes(K: control.StateSpace, wmin: float = SLOW_MODE_RAD_S) -> control.StateSpace:
    """Modal truncation of the controller's modes slower than ``wmin`` rad/s (real Schur form,
    the slow block dropped, not residualised). W3's 0.01 rad/s link-2 corner leaves a mode near
    −0.008 rad/s in every design: in the loop it lies along the equilibrium family, and after an
    initial offset it holds the leg 0.2–0.4° off for minutes (τ ≈ 120 s). Dropping it lowers the
    controller's gain below ~0.01 rad/s only; :func:`reduce` keeps the result if μ stays within
    its limit."""
    return _modal_cut(K, lambda w: w >= wmin, "truncate")


# ------------------------------------------------------------------ limits of performance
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


def fl_integral_lhs(omega: np.ndarray, S: np.ndarray, z1: float) -> float:
    """Left side of eq. (10): ∫0^∞ log|S(jω)| 2 z1/(z1² + ω²) dω, trapezoid on the grid given.

    ``S`` is the complex (or magnitude) response of the closed-loop sensitivity e1/d1 at
    ``omega`` (rad/s, increasing). The grid should reach well past where |S| → 1 on both ends;
    the tail beyond omega[-1] is dropped (log|S| → 0 there for a strictly proper loop).
    """
    omega = np.asarray(omega, float)
    if omega.ndim != 1 or len(omega) < 2 or np.any(np.diff(omega) <= 0):
        raise ValueError("omega: expected an increasing grid of at least 2 frequencies")
    f = np.log(np.abs(S)) * 2 * z1 / (z1**2 + omega**2)
    return float(np.trapezoid(f, omega))


# ------------------------------------------------------------------ CLI glue
def pulse_shelf_w3(level: float = 0.5, corner: float = 0.1, shelf: float = 0.15,
                   hi: float = 10.0) -> Tf:
    """W3 for link 1 with the Fig. 6 pulses in the disturbance set, as one lag-lead:
    level · (s/z + 1)/((s/corner + 1)(s/hi + 1)), z = corner · level/shelf. The text's 0.5 N·m
    below ``corner``, then a shelf at ``shelf`` N·m from z (0.33 rad/s) to ``hi``.

    Why a shelf: the text's W3 alone puts the 0.5 N·m, 0.3 s pulse of Fig. 6 ("the maximum
    disturbance torque included in the design") 100× outside the set (|W3(j1)| = 0.005 N·m),
    and such designs are lost before they saturate. 0.15 = 0.5 N·m × 0.3 s, the pulse's area
    per second of its main lobe (1/(3 s) … 1/(0.1 s)). The same band built as a sum,
    0.5/(s/corner + 1) + 0.15 s/((s + 0.3)(s/10 + 1)) (the design kept as
    designs/leg_mu_band_sum.json), carried a second pole at 0.3 rad/s, and the loop kept the pair
    (0.1, 0.3) as a slow oscillation along the equilibrium family; this shape has the corner
    and ``hi`` as its only poles."""
    z = corner * level / shelf
    return ((level / z, level), tuple(float(x) for x in np.polymul([1 / corner, 1.0],
                                                                   [1 / hi, 1.0])))


#: the encoder's quantisation noise at its rms, q/√12 (uniform over one count), not one count
RMS_W7 = tuple(q / math.sqrt(12) for q in PRINTED.W7)
#: what `synth leg-mu` designs by default (controllers/README.md: why each change)
#: link 1's low-frequency corner: the text's 0.01 rad/s models disturbances lasting ~100 s, and
#: the controller then "rejects" a pulse for that long after it ended (a θ2 tail of 0.38° 8 s
#: after the 0.2 N·m pulse); 0.1 rad/s, the printed W3's own link-2 corner, cuts it
W3_LINK1_CORNER = 0.1
DESIGN_WEIGHTS = replace(PRINTED, W3=(pulse_shelf_w3(corner=W3_LINK1_CORNER), TEXT_W3[1]),
                         W2=((0.025, 0.0), (1.0, 5.0)), W7=RMS_W7)
CHANGES = ("W3: both links 0.5 N.m at DC (the text; printed link 1 is 5 N.m), corners 0.1 rad/s "
           "(link 1; the printed link-2 corner) and 0.01 rad/s (link 2, the text); link 1 then "
           "a shelf at 0.15 N.m from 0.33 to 10 rad/s: the 0.5 N.m, 0.3 s pulse of Fig. 6 "
           "inside the disturbance set",
           "W2: scaled by 0.005 (5s/(s+5) -> 0.025s/(s+5)); encoder noise through W2 alone "
           "forces gamma ~ 3.3 with the printed level",
           "W7: one count / sqrt(12), the rms of the quantisation error (printed: one count)")
DEFAULT_ITER, DEFAULT_POINTS = 5, 80


def synthesize(theta1o: float, weights: Weights, omega: np.ndarray, n_iter: int,
               progress=None, params: dict | None = None) -> DkResult:
    """D-K iteration and reduction for the leg of ``params`` (physical overrides of
    ``derive.PARAMS``; default the paper's leg) linearised at theta1o."""
    res = dk_iteration(leg_plant(theta1o, params), weights, omega, n_iter, progress=progress)
    return reduce(res, progress=progress)


def _finite(x):
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_finite(v) for v in x]
    return None if isinstance(x, float) and not math.isfinite(x) else x


def result_json(res: DkResult, changed: list[str]) -> dict:
    return _finite({"gamma_hinf": res.gamma_hinf,
            "iterations": [it.to_json() for it in res.iterations],
            "mu_peak": res.analysis.peak, "mu_lower_peak": res.analysis.peak_lower,
            "order": res.K.nstates,
            "reduced_order": res.K_reduced.nstates if res.K_reduced is not None else None,
            "mu_reduced": res.analysis_reduced.peak if res.analysis_reduced else None,
            "reductions": res.reductions,
            "dc_performance_bound_printed": dc_performance_bound(res.leg, PRINTED),
            "weights_changed": changed})


def plot(res: DkResult, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    a = res.analysis
    ax.semilogx(a.omega, a.upper, "C0-", label=f"upper, order {res.K.nstates}")
    ax.semilogx(a.omega, a.lower, "C0--", label="lower")
    if res.analysis_reduced is not None:
        r = res.analysis_reduced
        ax.semilogx(r.omega, r.upper, "C1-", label=f"upper, reduced order {res.K_reduced.nstates}")
        ax.semilogx(r.omega, r.lower, "C1--", label="lower, reduced")
    ax.axhline(1.0, color="k", lw=0.5)
    ax.set_xlabel("ω (rad/s)")
    ax.set_ylabel("μ")
    ax.set_title("leg μ-synthesis: robust performance")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def add_parser(subparsers):
    """Register ``synth`` on the CLI's subparsers; the handler is ``args.func``."""
    p = subparsers.add_parser(
        "synth", help="μ-synthesis (D-K iteration) of the leg controller (paper §4–5, Fig. 3)",
        description="Build the Fig. 3 interconnection, run D-K iteration (H∞ steps with slycot, "
                    "μ upper and lower bounds, fitted D-scales), reduce the controller by "
                    "balanced truncation, and write it as a state-space file. Exit 0 if μ < 1, "
                    "1 if not, 2 on bad input.")
    p.add_argument("model", choices=("leg-mu",))
    p.add_argument("--out", metavar="CONTROLLER_FILE", help="write the (reduced) controller here")
    p.add_argument("--plot", metavar="MU.png", help="plot μ against frequency")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--iterations", type=int, default=DEFAULT_ITER, help="D-K iterations")
    p.add_argument("--points", type=int, default=DEFAULT_POINTS, help="frequency grid points")
    p.add_argument("--weights", default="design", metavar="design|printed|FILE.toml",
                   help="'printed': the §5 weights as printed; 'design': with the changes "
                        "listed in controllers/README.md (default); or a weights file "
                        "(format: controllers/weights_file.py, e.g. controllers/weights/*.toml)")
    p.add_argument("--theta1-deg", type=float, default=90.0, help="equilibrium θ1o (deg)")
    p.add_argument("--set", action="append", default=[], metavar="plant.P=VALUE",
                   help="design for a changed leg: physical parameter P of "
                        "plant_models/leg/derive.py (" + ", ".join(derive.PARAM_NAMES) +
                        "), e.g. plant.M1=18.2 or plant.n=50 (a new belt); repeatable; the "
                        "controller file records the leg it was designed on")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=run_synth)
    return p


def run_synth(args) -> int:
    import json
    import sys
    import time

    from testbench.errors import InputError, Problem

    if args.points < 2:
        raise InputError(Problem("--points", "", "a frequency grid of at least 2 points",
                                 str(args.points)))
    if args.iterations < 0:
        raise InputError(Problem("--iterations", "", "a number >= 0", str(args.iterations)))
    from .weights_file import weights_from_arg

    weights, changed = weights_from_arg(args.weights)  # a bad file: exit 2 before any work
    from plant_models.leg.params import plant_sets

    params = plant_sets(args.set)
    theta1o = math.radians(args.theta1_deg)
    try:
        derive.equilibrium(theta1o, params)
    except ValueError as e:
        raise InputError(Problem("--theta1-deg", "", "an angle with an equilibrium of this leg",
                                 f"{args.theta1_deg} ({e})")) from None
    omega = np.logspace(-3, 4, args.points)
    t0 = time.monotonic()
    show = not args.quiet and sys.stderr.isatty()
    total = 2 + 2 * args.iterations + 7
    done = [0]

    def progress(label: str) -> None:
        done[0] += 1
        if show:
            k = min(done[0], total)
            bar = "#" * (30 * k // total)
            sys.stderr.write(f"\rsynth [{bar:<30}] {label:<10} {time.monotonic() - t0:6.1f} s")
            sys.stderr.flush()

    res = synthesize(theta1o, weights, omega, args.iterations, progress, params)
    if show:
        sys.stderr.write("\n")
    out = result_json(res, changed)
    out["wall_s"] = round(time.monotonic() - t0, 1)
    out["plant"] = params  # the --set overrides of the paper's leg ({}: the paper's leg)
    if args.out:
        from .mu import write

        leg = res.leg
        write(args.out, res.K_reduced,
              {"theta1o": leg.theta1o, "theta2o": leg.theta2o, "teq": leg.teq},
              {"designed_by": "testbench synth leg-mu", "plant": {**derive.PARAMS, **params},
               "weights": weights.to_json(),
               "weights_changed": changed, "mu_upper_peak": res.analysis_reduced.peak,
               "mu_lower_peak": res.analysis_reduced.peak_lower, "full_order": res.K.nstates,
               "omega_grid": [float(omega[0]), float(omega[-1]), len(omega)],
               "iterations": out["iterations"], "gamma_hinf": res.gamma_hinf})
    if args.plot:
        plot(res, args.plot)
    code = 0 if (out["mu_reduced"] or math.inf) < 1 else 1
    if args.json:  # the CLI's envelope: outcome, exit_code (../shared/CLI.md)
        out = {"outcome": "passed" if code == 0 else "criteria_failed", "exit_code": code, **out}
        print(json.dumps(out, allow_nan=False, default=float))
    elif not args.quiet:
        w = sys.stderr.write
        w(f"γ (H∞, first K) = {res.gamma_hinf:.4g}\n")
        for i, it in enumerate(res.iterations):
            w(f"  iteration {i}: γ = {it.gamma:.4g}, μ upper = {it.mu_upper:.4g}, "
              f"lower = {it.mu_lower:.4g}, order {it.order}\n")
        w(f"best: μ = {out['mu_peak']:.4g} (order {out['order']}); reduced order "
          f"{out['reduced_order']}: μ = {out['mu_reduced']:.4g}\n")
    return code
