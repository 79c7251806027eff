"""``testbench synth leg-mu``: the command line of the leg's μ design (controllers/mu_synthesis.py).

``add_parser`` registers the verb, ``run_synth`` runs it: D-K iteration, reduction, the
controller file, the JSON report, and the progress bar on stderr (off with ``-q``).
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from plant_models.leg import derive

from .mu_synthesis import plot, result_json, synthesize
from .mu_weights import DEFAULT_ITER, DEFAULT_POINTS



def leg_at(args) -> tuple[dict, float]:
    """The leg of ``--set plant.K=V`` and ``--theta1-deg`` (rad), checked to have an
    equilibrium there (InputError naming --theta1-deg otherwise)."""
    from plant_models.leg.params import plant_sets
    from testbench.errors import InputError, Problem

    params = plant_sets(args.set)
    theta1o = math.radians(args.theta1_deg)
    try:
        derive.equilibrium(theta1o, params)
    except ValueError as e:
        raise InputError(Problem("--theta1-deg", "", "an angle with an equilibrium of this leg",
                                 f"{args.theta1_deg} ({e})")) from None
    return params, theta1o

class ProgressBar:
    """The synthesis' progress on stderr (a terminal, not ``--quiet``): ``bar(label)`` counts
    one of ``total`` phases, ``bar.close()`` ends the line. ``t0``: its start (monotonic)."""

    def __init__(self, total: int, quiet: bool):
        self.total, self.done, self.t0 = total, 0, time.monotonic()
        self.show = not quiet and sys.stderr.isatty()

    def __call__(self, label: str) -> None:
        self.done += 1
        if self.show:
            bar = "#" * (30 * min(self.done, self.total) // self.total)
            sys.stderr.write(f"\rsynth [{bar:<30}] {label:<10} "
                             f"{time.monotonic() - self.t0:6.1f} s")
            sys.stderr.flush()

    def close(self) -> None:
        if self.show:
            sys.stderr.write("\n")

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
    p.add_argument("--iterations", type=int, default=None,
                   help=f"D-K iterations (default {DEFAULT_ITER}; --robust: 3)")
    p.add_argument("--points", type=int, default=None,
                   help=f"frequency grid points (default {DEFAULT_POINTS}; --robust: 60)")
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
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar or summary")
    g = p.add_argument_group("robust design (issue 15 §2; controllers/mu_robust.py)")
    g.add_argument("--robust", action="store_true",
                   help="design against the real parametric uncertainty of the ±--box %% box "
                        "(14 real scalar blocks, treated as complex in the K step), with "
                        "integral action on θ1 (--integral is implied); the file has an "
                        "'integral' table and a third input")
    g.add_argument("--integral", action="store_true", help="integral action on θ1 (see --robust)")
    g.add_argument("--box", type=float, default=5.0, metavar="PCT",
                   help="half-width of the box on L1, Lc1x, Lc1y, Lc2, M1, M2, I1, I2, Im, in "
                        "%% of each (default 5, the Monte Carlo's)")
    g.add_argument("--perf-scale", type=float, default=1.0, metavar="S",
                   help="multiply every performance output by S (1: the design weights; "
                        "S < 1: every weighted performance gain allowed up to 1/S, the "
                        "performance given up for robustness)")
    g.add_argument("--integral-weight", type=float, default=None, metavar="W",
                   help="w_I of e_I = w_I ∫θ1 dt (default controllers/mu_robust_cli.py)")
    g.add_argument("--mixed-points", type=int, default=None, metavar="N",
                   help="frequencies of the final mixed real/complex μ bound (0: skip)")
    p.set_defaults(func=run_synth)
    return p


def run_synth(args) -> int:
    import json

    from testbench.errors import InputError, Problem

    if args.robust or args.integral:
        from .mu_robust_cli import run_robust

        return run_robust(args)
    args.iterations = DEFAULT_ITER if args.iterations is None else args.iterations
    args.points = DEFAULT_POINTS if args.points is None else args.points
    if args.points < 2:
        raise InputError(Problem("--points", "", "a frequency grid of at least 2 points",
                                 str(args.points)))
    if args.iterations < 0:
        raise InputError(Problem("--iterations", "", "a number >= 0", str(args.iterations)))
    from .weights_file import weights_from_arg

    weights, changed = weights_from_arg(args.weights)  # a bad file: exit 2 before any work
    params, theta1o = leg_at(args)
    omega = np.logspace(-3, 4, args.points)
    progress = ProgressBar(2 + 2 * args.iterations + 7, args.quiet)
    t0 = progress.t0
    res = synthesize(theta1o, weights, omega, args.iterations, progress, params)
    progress.close()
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
