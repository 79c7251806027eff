"""D-K iteration for the leg's μ design: D-scale fits, the scaled plant, H∞ steps, analysis.

``dk_iteration(leg, weights, omega, n_iter)`` returns a ``DkResult`` (the best controller, its
μ analysis, the iterations); ``analyze_mu(P, K, omega)`` is μ of one closed loop on a grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control
import numpy as np
from scipy.optimize import least_squares

from .mu_bounds import freqresp, mu_lower, mu_upper
from .mu_plant import BLOCKS, N_CON, N_MEAS, LegPlant, generalized_plant
from .mu_weights import PRINTED, Weights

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


#: ``control.hinfsyn``'s start of SLICOT SB10AD's γ bisection
HINFSYN_GAMMA = 1e100
#: exponents j of the probes 1e100·2⁻ʲ that ``hinf_step`` tries, in order (2⁻³³⁰: 4.57,
#: 2⁻³²²: 1170, 2⁻³¹²: 1.2e6, 2⁻²⁸²: 1.3e15, 2⁻²⁰⁰: 6.2e39); if none passes, hinfsyn's 1e100
PROBE_EXPONENTS = (330, 322, 312, 282, 200)
#: the start is the passing probe × 2^MARGIN_BITS, unless γmin < TINY (see ``hinf_step``)
MARGIN_BITS = 55
TINY = 2.0 ** -1000


def hinf_step(P: control.StateSpace) -> tuple[control.StateSpace, float]:
    """The γ-optimal H∞ controller of P and its γ: exactly ``control.hinfsyn``'s, faster.

    ``control.hinfsyn`` calls SLICOT SB10AD (JOB = 3) with γ = 1e100. SB10AD first computes a
    lower bound γmin (from D11 after its normalisation; "not admissible", INFO = 6, if
    γ ≤ γmin), then bisects with a step that starts at γ − γmin and halves on every test.
    While the tests pass, γ runs 1e100·2⁻ⁱ, each exact in floating point (x − x/2 is exact,
    and 1e100 − γmin rounds to 1e100). So from a start g = 1e100·2⁻ᵏ for which g − γmin also
    rounds to g, SB10AD tests the same γ values with the same step and state (GAMABS, INF) as
    from 1e100, from its k-th test on, and returns the same γ and controller to the bit,
    provided hinfsyn's run passed its k tests above g.

    The conditions come from probes. SB10AD with JOB = 4 (the same test at one γ) at
    p = 1e100·2⁻ʲ for j in ``PROBE_EXPONENTS``, the first that passes: a pass means p > γmin
    and p admissible, so every γ above p is (an H∞-suboptimal controller exists for every γ
    above an admissible one). Then g = p·2⁵⁵ puts γmin < p below a quarter of g's last bit;
    or g = p when JOB = 4 at ``TINY`` = 2⁻¹⁰⁰⁰ fails otherwise than with INFO = 6, i.e.
    γmin < 2⁻¹⁰⁰⁰ (the leg's plants, D11 = 0: γmin = 0), far below p's last bit.
    From 1e100 SB10AD makes ~330 more tests than from p; the probes cost ~2
    (tests/test_mu_hinf.py compares with hinfsyn on small plants and the leg's D-K plants)."""
    from slycot import sb10ad
    from slycot.exceptions import SlycotArithmeticError

    A, B, C, D = (np.asarray(m, float) for m in (P.A, P.B, P.C, P.D))
    dims = (A.shape[0], B.shape[1], C.shape[0], N_CON, N_MEAS)
    start = HINFSYN_GAMMA
    for j in PROBE_EXPONENTS:
        try:
            sb10ad(*dims, HINFSYN_GAMMA * 2.0 ** -j, A, B, C, D, job=4)
        except Exception:  # noqa: BLE001  (slycot: not admissible) -> the next probe up
            continue
        try:
            sb10ad(*dims, TINY, A, B, C, D, job=4)
            margin = 0  # admissible at 2⁻¹⁰⁰⁰: γmin is below it
        except SlycotArithmeticError as e:
            margin = MARGIN_BITS if e.info == 6 else 0  # 6: TINY ≤ γmin
        start = HINFSYN_GAMMA * 2.0 ** -(j - margin)  # exact: a power-of-two scaling
        break
    out = sb10ad(*dims, start, A, B, C, D, job=3)
    return control.ss(out[1], out[2], out[3], out[4]), float(out[0])


def dk_iteration(leg: LegPlant, weights: Weights = PRINTED, omega: np.ndarray | None = None,
                 n_iter: int = 4, max_d_order: int = 4, fit_tol: float = 0.1,
                 progress=None) -> DkResult:
    """D-K iteration; keeps the controller with the smallest μ upper bound."""
    omega = np.logspace(-3, 4, 120) if omega is None else omega
    P = generalized_plant(leg, weights)
    tick = progress or (lambda *_: None)
    K, gamma0 = hinf_step(P)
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
            K, gam = hinf_step(Ps)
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

