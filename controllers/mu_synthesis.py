"""μ-synthesis of the leg controller (paper §4–5, Fig. 3): the pipeline and its public names.

Our own code on python-control + slycot (``control.hinfsyn`` -> SLICOT SB10AD for each K step,
``control.balred`` -> AB09MD for the reduction). Why not ``dkpy``: 0.1.x, "no API stability
until 1.0", and its μ upper bound and H∞ step are LMIs through cvxpy (+ a conic solver), a
heavy dependency for a problem whose D-scales are a few positive scalars per frequency.

The pieces, one module each (all names are re-exported here, ``ms.generalized_plant`` etc.):

- ``mu_weights``: the §5 weights (``Weights``, ``PRINTED``, ``DESIGN_WEIGHTS``);
- ``mu_plant``: Fig. 3's generalised plant P, its block partition ``BLOCKS``, the DC bound;
- ``mu_bounds``: μ upper bound (D-scales, BFGS on log d) and lower bound (power iteration)
  on frequency responses, complex blocks;
- ``mu_dk``: D-scale fits, the scaled plant, D-K iteration, ``analyze_mu``;
- ``mu_reduce``: balanced truncation and the modal cuts;
- ``mu_cli``: ``testbench synth leg-mu``.

Block structure of M = F_l(P, K) (rows z, columns w): Δ1 1×1, four 1×1 for Δ2, Δperf 4×5
(all complex). μ upper bound: min over positive scalars d1..d5 (performance block d = 1) of
σ̄(D M D⁻¹). Lower bound: ρ(M Δ) for the Δ of the power iteration (Packard–Doyle), each a
valid lower bound since σ̄(Δ) = 1 and Δ has the structure. This module keeps ``synthesize``
(D-K then reduction), the JSON report, the plot and eq. (10)'s integral.
"""

from __future__ import annotations

import math

import numpy as np

from .mu_bounds import (_block_delta, _scaled_norm, _splits, freqresp, mu_lower,  # noqa: F401
                        mu_lower_one, mu_upper)
from .mu_dk import (DkResult, Iteration, MuAnalysis, _diag_ss, _fit_all,  # noqa: F401
                    analyze_mu, closed_loop, dk_iteration, fit_dscale, scaled_plant)
from .mu_plant import (BLOCKS, N_CON, N_MEAS, WD2, ZD2, LegPlant,  # noqa: F401
                       dc_performance_bound, generalized_plant, leg_plant, parametric_factors)
from .mu_reduce import (SLOW_MODE_RAD_S, _modal_cut, drop_slow_modes, reduce,  # noqa: F401
                        residualize_fast)
from .mu_weights import (CHANGES, DEFAULT_ITER, DEFAULT_POINTS, DESIGN_WEIGHTS,  # noqa: F401
                         PRINTED, RMS_W7, TEXT_W3, W3_LINK1_CORNER, Tf, Weights, _lists,
                         pulse_shelf_w3)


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
    """Register ``synth`` on the CLI's subparsers (``controllers/mu_cli.py``)."""
    from .mu_cli import add_parser as add

    return add(subparsers)
