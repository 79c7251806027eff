"""Structured singular value bounds on frequency responses: μ upper (D-scaled σ̄) and lower.

``freqresp`` gives M(jω) of a state-space system on a grid; ``mu_upper`` the D-scale bound per
frequency for complex blocks (BFGS on log d with the analytic gradient), ``mu_lower`` the
power-iteration lower bound (Packard–Doyle). ``blocks`` lists (rows, columns) of M per full
complex block, the last one's scale fixed at 1. Real blocks: ``controllers/mu_mixed.py``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize

from .mu_plant import BLOCKS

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

