"""Reduction of a D-K controller: balanced truncation, fast modes residualised, slow modes cut.

``reduce(res)`` keeps the smallest order whose μ stays within the limit (``DkResult`` from
``controllers/mu_dk.py``); ``drop_slow_modes`` and ``residualize_fast`` are modal cuts.
"""

from __future__ import annotations

import math
from dataclasses import replace

import control
import numpy as np

from .mu_dk import DkResult, analyze_mu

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

