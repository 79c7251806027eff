"""``testbench synth leg-mu --robust [--box PCT]``: the robust μ design with integral action.

``run_robust(args)`` validates the flags (exit 2), runs ``mu_robust.design`` (D-K on the box's
real blocks, integral on θ1), then the judgement of the final controller: the 2⁹ corners of
the box on the exact leg, the robust-stability lower bound of the worst vertex, and the mixed
real/complex upper bound on ``--mixed-points`` frequencies. Writes the controller file
(``--out``; format of ``controllers/mu.py`` with an ``integral`` table) and the JSON report.
Progress bar on stderr (off with ``-q`` or when stderr is not a terminal).
Exit 0 if the mixed upper bound of robust performance is below 1, 1 if not, 2 on bad input.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

#: defaults of the robust design (controllers/README.md: how they were chosen)
W_I = 8.0  # e_I = W_I ∫θ1 dt: crosses W6(θ1) near 0.1 rad/s, W3's link-1 corner
EPS_I = 1e-5  # rad·s: W7(θ1) / 3.6 rad/s, the integrated encoder error near the loop crossover
ITERATIONS, POINTS, MIXED_POINTS = 3, 60, 24


def _check(args) -> list:
    from testbench.errors import Problem

    bad = []
    if args.iterations is not None and args.iterations < 0:
        bad.append(Problem("--iterations", "", "a number >= 0", str(args.iterations)))
    if args.points is not None and args.points < 2:
        bad.append(Problem("--points", "", "a frequency grid of at least 2 points",
                           str(args.points)))
    if not (0 < args.box < 50):
        bad.append(Problem("--box", "", "a half-width in % between 0 and 50", str(args.box)))
    if not (args.perf_scale > 0 and math.isfinite(args.perf_scale)):
        bad.append(Problem("--perf-scale", "", "a number > 0", str(args.perf_scale)))
    if args.integral_weight is not None and not args.integral_weight > 0:
        bad.append(Problem("--integral-weight", "", "a number > 0", str(args.integral_weight)))
    if args.mixed_points is not None and args.mixed_points < 0:
        bad.append(Problem("--mixed-points", "", "a number >= 0", str(args.mixed_points)))
    return bad


def run_robust(args) -> int:
    import json

    from plant_models.leg import derive
    from testbench.errors import InputError

    from . import mu_robust as mr
    from .mu_cli import ProgressBar, leg_at
    from .mu_robust_plant import IntegralWeight, dc_integral_bound
    from .weights_file import weights_from_arg

    bad = _check(args)
    if bad:
        raise InputError(bad)
    weights, changed = weights_from_arg(args.weights)
    params, theta1o = leg_at(args)
    if args.perf_scale != 1.0:
        changed = [*changed, f"every performance output x {args.perf_scale:g} (--perf-scale)"]
    n_iter = ITERATIONS if args.iterations is None else args.iterations
    points = POINTS if args.points is None else args.points
    mixed_points = MIXED_POINTS if args.mixed_points is None else args.mixed_points
    integral = IntegralWeight(W_I if args.integral_weight is None else args.integral_weight,
                              EPS_I)
    spread = args.box / 100
    omega = np.logspace(-3, 4, points)
    progress = ProgressBar(2 + 2 * n_iter + 7 + 1 + mixed_points, args.quiet)
    t0 = progress.t0

    res = mr.design(spread, weights, integral, omega, n_iter, theta1o=theta1o, params=params,
                    progress=progress, perf_scale=args.perf_scale)
    wall_design = time.monotonic() - t0
    corners = mr.corners(res.K, theta1o, spread)
    progress("corners")
    grid = np.logspace(-3, 4, mixed_points)
    if corners["crossing_omega"]:  # the worst vertex's crossing: where real μ peaks
        grid = np.sort(np.append(grid, max(corners["crossing_omega"], 1e-6)))
    mixed = mr.mixed_bounds(res, grid, progress) if mixed_points else None
    progress.close()
    leg = res.leg
    out = {"box_pct": args.box, "perf_scale": args.perf_scale,
           "integral_weight": integral.w_i, "repetition": res.repetition,
           "iterations": [it.to_json() for it in res.iterations],
           "order": res.K_full.nstates, "reduced_order": res.K.nstates,
           "reductions": res.reductions,
           "mu_upper_complex": res.analysis.peak,
           "omega_peak_complex": float(omega[np.argmax(res.analysis.upper)]),
           "dc_integral_bound": dc_integral_bound(leg, weights),
           "corners": corners,
           "mixed": ({k: mixed[k] for k in ("rp_complex_peak", "rp_mixed_peak",
                                            "rs_complex_peak", "rs_mixed_peak")}
                     | {"points": mixed_points} if mixed else None),
           "weights_changed": changed, "plant": params,
           "wall_design_s": round(wall_design, 1),
           "wall_s": round(time.monotonic() - t0, 1)}
    if args.out:
        from .mu import write

        from .mu_synthesis import _finite

        write(args.out, res.K, {"theta1o": leg.theta1o, "theta2o": leg.theta2o, "teq": leg.teq},
              _finite({"designed_by": "testbench synth leg-mu --robust",
               "integral": {"antiwindup": "conditional",
                            "input": "third column of B and D: integral of (theta1 - "
                                     "theta1o) dt, rad.s"},
               "plant": {**derive.PARAMS, **params}, "weights": weights.to_json(),
               "weights_changed": changed, "box_pct": args.box,
               "integral_weight": integral.w_i, "integral_eps": integral.eps,
               "perf_scale": args.perf_scale,
               "mu_upper_peak": res.analysis.peak, "full_order": res.K_full.nstates,
               "omega_grid": [float(omega[0]), float(omega[-1]), len(omega)],
               "iterations": out["iterations"], "corners": corners,
               "mixed": mixed, "reductions": res.reductions}))
    mu_final = mixed["rp_mixed_peak"] if mixed else res.analysis.peak
    code = 0 if mu_final < 1 and corners["stable"] == corners["vertices"] else 1
    if args.json:
        from .mu_synthesis import _finite

        print(json.dumps(_finite({"outcome": "passed" if code == 0 else "criteria_failed",
                                  "exit_code": code, **out}), allow_nan=False, default=float))
    elif not args.quiet:
        w = sys.stderr.write
        for i, it in enumerate(res.iterations):
            w(f"  iteration {i}: γ = {it.gamma:.4g}, μ upper (complex) = {it.mu_upper:.4g}, "
              f"order {it.order}\n")
        w(f"reduced order {res.K.nstates}: μ upper (complex) = {res.analysis.peak:.4g}; "
          f"corners stable {corners['stable']}/{corners['vertices']}; μ_RS lower "
          f"{corners['mu_rs_lower_exact_leg']:.4g}\n")
        if mixed:
            w(f"mixed upper: robust performance {mixed['rp_mixed_peak']:.4g}, robust "
              f"stability {mixed['rs_mixed_peak']:.4g}\n")
    return code
