"""The ±x % box of the leg's physical parameters as first-order real blocks: ∂[A B]/∂δ and
their SVD factors (the pieces both the robust design, ``controllers/mu_robust*.py``, and the
analysis of a loop over the box, ``rigs/leg/mu_parametric.py``, use; that module's docstring
says what they are).
"""

from __future__ import annotations

import math

import numpy as np

from plant_models.leg import derive

#: the box's parameters, in the Monte Carlo's order (testbench/montecarlo.py PHYSICAL)
BOX = ("L1", "Lc1x", "Lc1y", "Lc2", "M1", "M2", "I1", "I2", "Im")


def _ab(theta1o: float, params: dict) -> np.ndarray:
    A, B, _ = derive.linearize(theta1o, params)
    return np.hstack([A, B])


def derivatives(theta1o: float = math.pi / 2, spread: float = 0.05,
                params: dict | None = None, h: float = 1e-3) -> list[np.ndarray]:
    """Nᵢ = ∂[A B]/∂δᵢ at δ = 0 (per unit δ, p = p₀(1 + spread δ)), central differences."""
    base = {**derive.PARAMS, **(params or {})}
    out = []
    for name in BOX:
        up, dn = dict(base), dict(base)
        up[name] = base[name] * (1 + spread * h)
        dn[name] = base[name] * (1 - spread * h)
        out.append((_ab(theta1o, up) - _ab(theta1o, dn)) / (2 * h))
    return out


def factors(Ns: list[np.ndarray], tol: float = 1e-9) -> list[tuple[np.ndarray, np.ndarray]]:
    """(Uᵢ, Vᵢ) with Nᵢ = Uᵢ Vᵢᵀ, rank rᵢ = singular values above tol × the largest of all."""
    top = max(np.linalg.norm(N, 2) for N in Ns)
    out = []
    for N in Ns:
        U, s, Vt = np.linalg.svd(N)
        r = int(np.sum(s > tol * top))
        out.append((U[:, :r] * s[:r], Vt[:r].T))
    return out


def first_unstable(unstable, alpha_max: float, steps: int) -> float:
    """Least α in (0, alpha_max] with ``unstable(α)`` (inf if none): the first grid point of
    ``steps`` that is unstable, then 30 bisections between it and the stable one before."""
    lo = 0.0
    for a in np.linspace(0, alpha_max, steps + 1)[1:]:
        if unstable(a):
            hi = a
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if unstable(mid) else (mid, hi)
            return hi
        lo = a
    return math.inf
