"""``testbench optimize-gait SCENARIO``: the biped paper's §VI, minimise Ĵ(a) under c1–c4.

Ĵ(a) = ∫ u1² + u2² dt over one step from x0 = Δ(σ_a(ω̂)), ω̂ = 1.55 rad/s, to the impact
(at most ``time_limit`` = 2 s), run on the co-simulation master with the HZD controller on the
outputs (23)–(24) with coefficients a = (a1_0..a1_3, a2_0..a2_3); start: the original outputs
(6), a = (θ3d, 0, 0, 0, 0, 0, 0, 0). Constraints c ≤ 0, from the same run:

    c1 = ω̂ − 0.99 λ(ω̂)        c2 = ‖y(t̄)‖ − y_tol  (θ1(t̄) = θ1d/2)
    c3 = |F_T/F_N| − μ         c4 = −ż2⁺ (the new swing foot leaves the ground)

c2 as printed (‖y‖ ≤ 0) cannot hold for a sampled controller (|y| ~ 1e-5 rad): it is relaxed
to the "settled" tolerance ``y_tol`` of testbench/poincare.py (1e-3 rad). μ (``mu``) is not
given by the paper: default 0.7, a dry rubber sole on a hard floor (section [optimize]).

σ_a: the pre-impact state on S ∩ Z of the outputs being optimised,
σ_a(ω) = (θ1d, −θ1d, η1(θ1d), ω, η2′(θ1d) ω, η1′(θ1d) ω) — h^a = 0 and L_f h^a = 0 there, so
λ is the restriction of the Poincaré map to the zero dynamics of these outputs, as Theorem 1
needs; σ of §V is the case a = original. (θ2 = −θ1d because η2(θ1d) = −θ1d by eq. (24).)

Solver: scipy.optimize.minimize SLSQP (the paper used MATLAB's SQP ``constr``), gradients by
forward differences with step 1e-3 (one ~0.3 s run each; J and c1–c4 share the run, cached),
on J/J(a0) under scaled constraints with a margin (see C_SCALE); the answer is the feasible run
of lowest J (every c_i ≤ 0 as measured, not to a solver tolerance).
Afterwards: the fixed point of λ for the new outputs (brentq on [omega_min, omega_max]), its
slope, and the peak torque and J on the cycle. Section [optimize]: mu, omega_hat, maxiter,
omega_min, omega_max.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np

from .errors import InputError, Problem
from .poincare import load_setup, one_step

KEYS = ("mu", "omega_hat", "maxiter", "omega_min", "omega_max")
DEFAULTS = {"mu": 0.7, "omega_hat": 1.55, "maxiter": 40, "omega_min": 1.3, "omega_max": 1.9}


def sigma_a(omega: float, a, theta1d: float) -> np.ndarray:
    a1, a2 = np.asarray(a[:4]), np.asarray(a[4:8])
    t = theta1d
    eta1 = sum(a1[k] * t**k for k in range(4))
    deta1 = sum(k * a1[k] * t ** (k - 1) for k in range(1, 4))
    p2 = sum(a2[k] * t**k for k in range(4))
    deta2 = -1.0 + p2 * 2 * t  # d/dθ1 of −θ1 + P(θ1)(θ1² − θ1d²) at θ1d
    return np.array([t, -t, eta1, omega, deta2 * omega, deta1 * omega])


class Problem6:
    """J and c1..c4 of one step, cached per a."""

    def __init__(self, setup, mu: float, omega_hat: float):
        self.s = setup
        self.mu, self.w = mu, omega_hat
        self._cache: dict[tuple, dict] = {}
        self.runs = 0

    def setup_for(self, a):
        ctl = {**self.s.controller_params, "a": [float(v) for v in a]}
        return replace(self.s, controller_params=ctl)

    def eval(self, a) -> dict:
        key = tuple(np.round(np.asarray(a, float), 12))
        if key not in self._cache:
            s = self.setup_for(a)
            self.runs += 1
            st = one_step(s, self.w, sigma_a(self.w, a, s.theta1d))
            ok = st.reason in ("ok", "not_settled")
            lam = st.extra.get("lam_raw", 0.0) if ok else 0.0
            yh = st.extra.get("y_half", math.nan)
            self._cache[key] = {
                "J": st.energy_J if math.isfinite(st.energy_J) else 1e6, "reason": st.reason,
                "c": [self.w - 0.99 * lam,
                      (yh if math.isfinite(yh) else 1.0) - self.s.y_tol,
                      (st.extra.get("force_ratio", 10.0) if ok else 10.0) - self.mu,
                      -(st.extra.get("swing_foot_vz", -1.0) if ok else -1.0)],
                "peak_torque": st.peak_torque, "lam": lam if ok else None}
        return self._cache[key]


def fixed_point(p: Problem6, a, lo: float, hi: float) -> dict | None:
    from scipy.optimize import brentq

    s = p.setup_for(a)

    def lam(w):
        st = one_step(s, w, sigma_a(w, a, s.theta1d))
        return st.lam

    grid = np.linspace(lo, hi, 7)
    vals = [lam(w) for w in grid]
    for (w0, v0), (w1, v1) in zip(zip(grid, vals), zip(grid[1:], vals[1:])):
        if v0 is None or v1 is None or (v0 - w0) * (v1 - w1) > 0:
            continue
        try:
            ws = brentq(lambda w: (lam(w) or math.nan) - w, w0, w1, xtol=1e-6)
        except ValueError:
            continue
        h = 5e-3
        lp, lm = lam(ws + h), lam(ws - h)
        slope = (lp - lm) / (2 * h) if lp is not None and lm is not None else math.nan
        st = one_step(s, ws, sigma_a(ws, a, s.theta1d))
        return {"omega": ws, "slope": slope, "stable": bool(abs(slope) < 1),
                "period_s": st.period_s, "peak_torque": float(st.peak_torque),
                "energy_J": float(st.energy_J)}
    return None


# Scaling and margin for SLSQP. Unscaled, J ~ 1e3 N²m²s with ∂J/∂a ~ 2e3 makes SLSQP's first
# (identity-Hessian) step ~2e3 rad long: the robot falls and the line search ends at a0. So the
# solver sees J/J(a0) and c_i/C_SCALE_i + MARGIN (c2 in units of y_tol, the rest in their own
# units, all O(0.1..1) at a0). SLSQP accepts points with constraint violations up to its
# tolerance; the margin (1e-3 in scaled units: 1e-3 rad/s on c1, 1e-6 rad on c2, 1e-3 on c3,
# 1e-3 m/s on c4) keeps its answer strictly inside c ≤ 0.
C_SCALE = (1.0, None, 1.0, 1.0)  # None: y_tol, known only from the setup
MARGIN = 1e-3


def optimize(setup, mu: float, omega_hat: float, maxiter: int, lo: float, hi: float,
             with_fixed_point: bool = True) -> dict:
    """SLSQP on J/J(a0) under c ≤ −margin. The answer is the run of lowest J among all those
    SLSQP made (iterates and finite-difference points) with every c_i ≤ 0: each is a real
    closed-loop step, so a solver that stops infeasible or early still yields a checked point;
    if none beats a0, a0 is kept."""
    from scipy.optimize import minimize

    p = Problem6(setup, mu, omega_hat)
    a0 = np.array([setup.theta3d, 0, 0, 0, 0, 0, 0, 0], float)
    r0 = p.eval(a0)
    scale = [setup.y_tol if v is None else v for v in C_SCALE]
    cons = [{"type": "ineq", "fun": (lambda a, i=i: -(p.eval(a)["c"][i] / scale[i] + MARGIN))}
            for i in range(4)]
    res = minimize(lambda a: p.eval(a)["J"] / r0["J"], a0, method="SLSQP", constraints=cons,
                   options={"maxiter": maxiter, "eps": 1e-3, "ftol": 1e-6})
    best = min(((k, r) for k, r in p._cache.items() if max(r["c"]) <= 0 and r["J"] < r0["J"]),
               key=lambda kr: kr[1]["J"], default=None)
    if best is None:
        a1, r1 = a0, r0
        note = f"no feasible point below J(a0) ({res.message})"
    else:
        a1, r1 = np.array(best[0]), best[1]
        note = str(res.message)
    out = {"before": {"a": a0.tolist(), "J": r0["J"], "c": r0["c"],
                      "peak_torque": float(r0["peak_torque"]), "lambda": r0["lam"]},
           "after": {"a": a1.tolist(), "J": r1["J"], "c": r1["c"],
                     "peak_torque": float(r1["peak_torque"]), "lambda": r1["lam"]},
           "iterations": int(res.nit), "runs": p.runs, "solver": note, "mu": mu,
           "omega_hat": omega_hat,
           "paper": {"J_before": 1360, "J_after": 761, "peak_torque_after": 85,
                     "fixed_point_after": 1.56,
                     "a_after": [0.512, 0.073, 0.035, -0.819, -2.27, 3.26, 3.11, 1.89]}}
    if with_fixed_point:
        out["fixed_point"] = fixed_point(p, a1, lo, hi)
    return out


def load(path: str, sets: list[str]) -> tuple:
    """The poincare setup (time_limit 2 s: T̂ of eq. 22) and the [optimize] values; bad input
    of both parts is reported together, each problem naming the file and the field."""
    from .scenario import apply_sets

    problems = []
    try:
        setup = load_setup(path, sets, {})
    except InputError as e:
        setup = None
        problems += e.problems
    raw = tomllib.loads(Path(path).read_text())
    apply_sets(raw, sets)
    o = {**DEFAULTS}
    for k, v in raw.get("optimize", {}).items():
        if k not in KEYS:
            problems.append(Problem(path, f"optimize.{k}", f"one of {list(KEYS)}", repr(k)))
        elif isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
            problems.append(Problem(path, f"optimize.{k}", "a number > 0", repr(v)))
        elif k == "maxiter" and int(v) != v:
            problems.append(Problem(path, "optimize.maxiter", "a whole number >= 1", repr(v)))
        else:
            o[k] = int(v) if k == "maxiter" else float(v)
    if o["omega_min"] >= o["omega_max"]:
        problems.append(Problem(path, "optimize.omega_min", "omega_min < omega_max",
                                f"{o['omega_min']} >= {o['omega_max']}"))
    if problems:
        raise InputError(problems)
    return replace(setup, time_limit=2.0), o


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("optimize-gait", help="biped: minimise the step energy over the "
                              "output coefficients (eqs. 22-24) under c1-c4",
                              description=__doc__.split("\n")[0])
    p.add_argument("scenario", help="biped scenario TOML (hzd controller; optional [optimize])")
    p.add_argument("--maxiter", type=int, help="SLSQP iterations (default [optimize] or 40)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one scenario value, e.g. optimize.mu=0.5")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run_optimize)
    return p


def run_optimize(args) -> int:
    sets = list(args.set or [])
    setup, o = load(args.scenario, sets)
    if args.maxiter is not None:
        if args.maxiter < 1:
            raise InputError("--maxiter: expected a whole number >= 1")
        o["maxiter"] = args.maxiter
    t0 = time.perf_counter()
    res = optimize(setup, float(o["mu"]), float(o["omega_hat"]), int(o["maxiter"]),
                   float(o["omega_min"]), float(o["omega_max"]))
    res["wall_s"] = round(time.perf_counter() - t0, 1)
    if args.json:
        print(json.dumps({"outcome": "passed", "exit_code": 0, **res},
                         default=lambda x: None))
        return 0
    b, a, fp = res["before"], res["after"], res.get("fixed_point")
    w = sys.stdout.write
    w(f"{args.scenario}: {res['iterations']} SLSQP iterations, {res['runs']} runs, "
      f"{res['wall_s']} s ({res['solver']}); mu = {res['mu']}\n")
    w(f"  J: {b['J']:.1f} -> {a['J']:.1f}   (paper Table I: 1,360 -> 761)\n")
    w(f"  a1 = {np.round(a['a'][:4], 4).tolist()}   (paper: 0.512 0.073 0.035 -0.819)\n")
    w(f"  a2 = {np.round(a['a'][4:], 4).tolist()}   (paper: -2.27 3.26 3.11 1.89)\n")
    w(f"  c1..c4 = {np.round(a['c'], 5).tolist()} (all <= 0)\n")
    w(f"  peak torque over the step: {b['peak_torque']:.1f} -> {a['peak_torque']:.1f} N·m "
      f"(paper: ~800 -> 85)\n")
    if fp:
        w(f"  fixed point ω* = {fp['omega']:.5f} rad/s, λ′ = {fp['slope']:.4f} "
          f"({'stable' if fp['stable'] else 'unstable'}), period {fp['period_s']:.3f} s, "
          f"peak torque {fp['peak_torque']:.1f} N·m, J = {fp['energy_J']:.1f} (paper: ≈ 1.56)\n")
    else:
        w("  no fixed point found in the range\n")
    return 0
