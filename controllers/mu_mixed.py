"""Mixed real/complex μ upper bound (D-G scales) on one matrix, and a brute-force check.

Use: ``mixed_mu_upper(M, kinds)`` with ``kinds`` one entry per scalar row/column group, each
``("r", 1)`` for a real scalar δ (a parameter), or ``("c", n)`` for an n×n full complex block;
M is square (Σ n × Σ n). Pad a non-square complex block with zero columns first
(``pad_square``): [M 0] with a square Δ has the μ of M with the original Δ, since only the
rows of Δ that meet M's columns matter and σ̄ of those rows ranges over the same ball.

The bound is the LMI of Fan–Tits–Doyle (1991) / Young–Newlin–Doyle (1995): μ(M) ≤ β if there
are D = diag(dᵢ Iₙᵢ) > 0 and a real diagonal G, nonzero on real scalars only, with

    Mᴴ D M + j(G M − Mᴴ G) − β² D < 0.

With N = D^½ M D^-½ and Ĝ = G D⁻¹ (diagonal, so it commutes with D) this is
H = Nᴴ N + j(Ĝ N − Nᴴ Ĝ) < β² I, so **every** (d, ĝ) gives the valid bound
β = √max(λ̄(H), 0); BFGS lowers it, from the complex bound's scales (ĝ = 0, where
λ̄(H) = σ̄(N)²). Hence the ordering: mixed upper ≤ complex upper (D scales only) for the same
d, and the complex one is what treating every real δ as complex gives. Repeated real
parameters (δ I_r) are given as r independent real scalars: diagonal D and G, a subset of the
full scalings the repeated block allows, so the bound is valid and possibly conservative.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.optimize import minimize

Kinds = Sequence[tuple[str, int]]


def pad_square(M: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """M with its last (rows × cols) complex block padded with zero columns (or rows) to square."""
    p, q = M.shape
    n = max(rows, cols)
    out = np.zeros((p - rows + n, q - cols + n), complex)
    out[:p, :q] = M
    return out


def _index(kinds: Kinds):
    starts = np.cumsum([0] + [n for _, n in kinds])
    real = np.array([k == "r" for k, _ in kinds])
    return starts, real


def _h_and_grad(x: np.ndarray, M: np.ndarray, kinds: Kinds, fixed_last: bool):
    """λ̄(H(x)) and its gradient; x = [log d for all blocks but the last (d = 1 there) if
    fixed_last, ĝ for each real block]."""
    starts, real = _index(kinds)
    nb = len(kinds)
    nd = nb - 1 if fixed_last else nb
    logd, g = x[:nd], x[nd:]
    s = np.ones(M.shape[0])
    for i in range(nd):
        s[starts[i]:starts[i + 1]] = math.exp(0.5 * logd[i])
    gd = np.zeros(M.shape[0])
    gd[starts[:-1][real]] = g
    N = s[:, None] * M / s[None, :]
    H = N.conj().T @ N + 1j * (gd[:, None] * N - N.conj().T * gd[None, :])
    w, V = np.linalg.eigh(H)
    lam, v = float(w[-1]), V[:, -1]
    a, b = N @ v, gd * v
    Nha, Nhb = N.conj().T @ a, N.conj().T @ b
    grad = np.empty(len(x))
    for i in range(nd):
        sl = slice(starts[i], starts[i + 1])
        da = 0.5 * (np.vdot(a[sl], a[sl]) - np.vdot(Nha[sl], v[sl]))  # aᴴ ∂N v
        db = 0.5 * (np.vdot(b[sl], a[sl]) - np.vdot(Nhb[sl], v[sl]))  # bᴴ ∂N v
        grad[i] = 2 * da.real - 2 * db.imag
    ir = starts[:-1][real]
    grad[nd:] = -2 * np.imag(v[ir].conj() * a[ir])
    return lam, grad


def mixed_mu_upper(M: np.ndarray, kinds: Kinds, x0: np.ndarray | None = None,
                   fixed_last: bool = True, real_as_complex: bool = False):
    """(β, x): the D-G upper bound on μ of square M for the structure ``kinds``, and its scales.

    ``real_as_complex``: G = 0 (the complex-μ bound with the same D, which is what treating the
    real parameters as complex scalars gives). ``fixed_last``: the last block's d is 1 (no loss:
    the bound is invariant to one common scale). A start x0 from a neighbouring frequency."""
    kinds = list(kinds)
    if M.shape != (sum(n for _, n in kinds),) * 2:
        raise ValueError(f"M: expected square {sum(n for _, n in kinds)}, got {M.shape}")
    nd = len(kinds) - 1 if fixed_last else len(kinds)
    nr = 0 if real_as_complex else int(sum(k == "r" for k, _ in kinds))
    if real_as_complex:
        kinds = [("c", n) for _, n in kinds]
    x = np.zeros(nd + nr) if x0 is None or len(x0) != nd + nr else np.asarray(x0, float)
    if len(x) == 0:
        return math.sqrt(max(_h_and_grad(x, M, kinds, fixed_last)[0], 0.0)), x
    bounds = [(-40.0, 40.0)] * nd + [(-1e6, 1e6)] * nr
    best = None
    for start in (x, np.zeros_like(x)):
        r = minimize(_h_and_grad, start, args=(M, kinds, fixed_last), jac=True,
                     method="L-BFGS-B", bounds=bounds,
                     options={"maxiter": 400, "ftol": 1e-12, "gtol": 1e-10})
        if best is None or r.fun < best.fun:
            best = r
    lam = _h_and_grad(best.x, M, kinds, fixed_last)[0]  # evaluated: valid whatever the optimiser
    return math.sqrt(max(lam, 0.0)), best.x


def mixed_mu_upper_grid(Mw: np.ndarray, kinds: Kinds, real_as_complex: bool = False,
                        fixed_last: bool = True) -> np.ndarray:
    """The bound per frequency of a response (n_ω, n, n), warm-started along the grid."""
    out = np.empty(len(Mw))
    x = None
    for k, M in enumerate(Mw):
        out[k], x = mixed_mu_upper(M, kinds, x, fixed_last, real_as_complex)
    return out


def real_mu_2x2(M: np.ndarray) -> float:
    """Exact μ of a 2×2 complex M for two independent real scalars (the oracle of a test).

    det(I − M diag(δ1, δ2)) = 1 − m11 δ1 − m22 δ2 + det(M) δ1 δ2 = 0 with δ1 = t real gives
    δ2 = (1 − m11 t)/(m22 − det(M) t), real where Im((1 − m11 t) conj(m22 − det(M) t)) = 0: a
    real quadratic in t. μ = 1 / min max(|δ1|, |δ2|) over those real roots (0 if none)."""
    m11, m22, dt = complex(M[0, 0]), complex(M[1, 1]), complex(np.linalg.det(M))
    if not np.any(np.asarray(M).imag):  # real M: a curve of real roots, min of max on it
        return _real_mu_2x2_real(m11.real, m22.real, dt.real)
    # (1 − m11 t)(conj(m22) − conj(dt) t): imaginary part c0 + c1 t + c2 t²
    c0 = m22.conjugate().imag
    c1 = (-dt.conjugate() - m11 * m22.conjugate()).imag
    c2 = (m11 * dt.conjugate()).imag
    roots = np.roots([c2, c1, c0]) if abs(c2) + abs(c1) > 0 else np.array([])
    best = math.inf
    for t in roots:
        if abs(t.imag) > 1e-9 * max(1.0, abs(t)):
            continue
        t = t.real
        den = m22 - dt * t
        if abs(den) < 1e-300:
            continue
        d2 = (1 - m11 * t) / den
        best = min(best, max(abs(t), abs(d2)))
    return 0.0 if not math.isfinite(best) else 1.0 / best


def _real_mu_2x2_real(m11: float, m22: float, dt: float) -> float:
    """Real M: every t gives a real δ2(t), a Möbius map without critical points, so the least
    max(|t|, |δ2|) lies where |t| = |δ2| (t (m22 − dt t) = ±(1 − m11 t)) or where one is 0."""
    cands = []
    if m11 != 0:
        cands.append(abs(1 / m11))  # δ2 = 0
    if m22 != 0:
        cands.append(abs(1 / m22))  # δ1 = 0
    for sg in (1.0, -1.0):  # −dt t² + (m22 + sg m11) t − sg = 0
        for t in np.roots([-dt, m22 + sg * m11, -sg]) if (dt or m22 + sg * m11) else []:
            if abs(t.imag) < 1e-12 * max(1.0, abs(t)):
                cands.append(abs(t.real))
    return 1.0 / min(cands) if cands else 0.0
