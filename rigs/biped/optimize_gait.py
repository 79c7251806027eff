"""``testbench optimize-gait SCENARIO``: the biped paper's §VI, minimise Ĵ(a) under c1–c4.

Ĵ(a) = ∫ u1² + u2² dt over one step from x0 = Δ(σ_a(ω̂)), ω̂ = 1.55 rad/s, to the impact
(at most ``time_limit`` = 2 s), run on the co-simulation master with the HZD controller on the
outputs (23)–(24) with coefficients a = (a1_0..a1_3, a2_0..a2_3); start: the original outputs
(6), a = (θ3d, 0, 0, 0, 0, 0, 0, 0). Constraints c ≤ 0, from the same run:

    c1 = ω̂ − 0.99 λ(ω̂)        c2 = ‖y(t̄)‖ − y_tol  (θ1(t̄) = θ1d/2)
    c3 = |F_T/F_N| − μ         c4 = −ż2⁺ (the new swing foot leaves the ground)

c2 as printed (‖y‖ ≤ 0) cannot hold for a sampled controller (|y| ~ 1e-5 rad): it is relaxed
to the "settled" tolerance ``y_tol`` of rigs/biped/poincare.py (1e-3 rad). μ (``mu``) is not
given by the paper: default 0.7, a dry rubber sole on a hard floor (section [optimize]).

σ_a (``start = "zero_dynamics"``, the default): the pre-impact state on S ∩ Z of the outputs
being optimised, σ_a(ω) = (θ1d, −θ1d, η1(θ1d), ω, η2′(θ1d) ω, η1′(θ1d) ω) — h^a = 0 and
L_f h^a = 0 there, so λ is the restriction of the Poincaré map to the zero dynamics of these
outputs, as Theorem 1 needs; σ of §V is the case a = original. (θ2 = −θ1d because
η2(θ1d) = −θ1d by eq. (24).) ``start = "sigma"`` starts from Δ(σ(ω̂)) with §V's σ whatever a
is — eq. (22) read literally, off the manifold of h^a for a ≠ a0 — to reproduce the paper's
numbers (plant_models/biped/README.md, "Section VI: our optimum vs Table I"). The fixed point
is always that of λ on S ∩ Z^a (σ_a).

Solver: scipy.optimize.minimize SLSQP (the paper used MATLAB's SQP ``constr``) in scaled
variables z_k = a1_k θ1d^k, z_{4+k} = a2_k θ1d^(k+2) — each the size of its term of η at
θ1 = θ1d, so ∂J/∂z spans ~12× instead of ~1300× for ∂J/∂a — on J/J(a0) under
c_i/C_SCALE_i + MARGIN ≤ 0. Gradients of J and c1–c4 by forward differences of step
``fd_step`` (1e-6 in z) from one set of 8 runs (J and c share each run, cached). Ĵ is smooth at
that scale: the FMU locates the impact to 1e-13 s and the last partial sample is integrated to
it; the central difference quotient of J is the same to 4 digits for steps 1e-7..1e-2.
Afterwards: the fixed point of λ (brentq on [omega_min, omega_max]), its slope, and the peak
torque and J on the cycle, for the original and the optimised outputs.
Section [optimize]: mu, omega_hat, maxiter, ftol, fd_step, omega_min, omega_max, start, a0.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace

import numpy as np

from plant_models.biped import derive

from testbench.errors import InputError
from rigs.biped.poincare import Setup, one_step, setup_and_scenario
from rigs.biped.sections import Options, Start

PAPER = {"J_before": 1360, "J_after": 761, "peak_torque_before": 800, "peak_torque_after": 85,
         "fixed_point_after": 1.56,
         "a_after": [0.512, 0.073, 0.035, -0.819, -2.27, 3.26, 3.11, 1.89]}


def original_a(setup: Setup) -> np.ndarray:
    return np.array([setup.theta3d, 0, 0, 0, 0, 0, 0, 0], float)


def sigma_a(omega: float, a, theta1d: float) -> np.ndarray:
    a1, a2 = np.asarray(a[:4]), np.asarray(a[4:8])
    t = theta1d
    eta1 = sum(a1[k] * t**k for k in range(4))
    deta1 = sum(k * a1[k] * t ** (k - 1) for k in range(1, 4))
    p2 = sum(a2[k] * t**k for k in range(4))
    deta2 = -1.0 + p2 * 2 * t  # d/dθ1 of −θ1 + P(θ1)(θ1² − θ1d²) at θ1d
    return np.array([t, -t, eta1, omega, deta2 * omega, deta1 * omega])


def z_scale(theta1d: float) -> np.ndarray:
    """z = a · z_scale: a1_k θ1d^k and a2_k θ1d^(k+2), the terms of η1, η2 + θ1 at θ1 ≈ θ1d."""
    return np.array([theta1d**k for k in range(4)] + [theta1d ** (k + 2) for k in range(4)])


class Problem6:
    """J and c1..c4 of one step, cached per a."""

    def __init__(self, setup: Setup, mu: float, omega_hat: float,
                 start: Start = "zero_dynamics"):
        self.s = setup
        self.mu, self.w, self.start = mu, omega_hat, start
        self._cache: dict[tuple, dict] = {}
        self.runs = 0

    def setup_for(self, a) -> Setup:
        ctl = {**self.s.controller_params, "a": [float(v) for v in a]}
        return replace(self.s, controller_params=ctl)

    def x_minus(self, a) -> np.ndarray:
        if self.start == "sigma":
            return derive.sigma(self.w, self.s.theta1d, self.s.theta3d)
        return sigma_a(self.w, a, self.s.theta1d)

    def eval(self, a) -> dict:
        key = tuple(np.asarray(a, float).tolist())
        if key not in self._cache:
            s = self.setup_for(a)
            self.runs += 1
            st = one_step(s, self.w, self.x_minus(a))
            ok = st.reason in ("ok", "not_settled")
            lam = st.extra.get("lam_raw", 0.0) if ok else 0.0
            yh = st.extra.get("y_half", math.nan)
            self._cache[key] = {
                "J": float(st.energy_J) if math.isfinite(st.energy_J) else 1e6,
                "reason": st.reason,
                "c": [self.w - 0.99 * lam,
                      (float(yh) if math.isfinite(yh) else 1.0) - self.s.y_tol,
                      (st.extra.get("force_ratio", 10.0) if ok else 10.0) - self.mu,
                      -(st.extra.get("swing_foot_vz", -1.0) if ok else -1.0)],
                "peak_torque": float(st.peak_torque), "lambda": lam if ok else None,
                "step_s": float(st.period_s)}
        return self._cache[key]


def fixed_point(p: Problem6, a, lo: float, hi: float) -> dict | None:
    """The fixed point of λ on S ∩ Z^a (starts Δ(σ_a(ω))) in [lo, hi], its slope by a central
    difference (h = 5e-3) and the cycle's period, peak torque and J."""
    from scipy.optimize import brentq

    s = p.setup_for(a)

    def lam(w):
        return one_step(s, w, sigma_a(w, a, s.theta1d)).lam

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


def _point(r: dict, a) -> dict:
    return {"a": [float(v) for v in a], "J": r["J"], "c": [float(c) for c in r["c"]],
            "peak_torque": r["peak_torque"], "lambda": r["lambda"], "step_s": r["step_s"]}


def evaluate(setup: Setup, opts: Options, with_fixed_point: bool = True) -> dict:
    """J, c1..c4, peak torque and (optionally) the fixed point at opts.a0, no optimisation."""
    p = Problem6(setup, opts.mu, opts.omega_hat, opts.start)
    a = np.array(opts.a0, float) if opts.a0 is not None else original_a(setup)
    out = {"point": _point(p.eval(a), a), "mu": opts.mu, "omega_hat": opts.omega_hat,
           "start": opts.start, "runs": p.runs, "paper": PAPER}
    if with_fixed_point:
        out["fixed_point"] = fixed_point(p, a, opts.omega_min, opts.omega_max)
    return out


def optimize(setup: Setup, opts: Options, with_fixed_point: bool = True) -> dict:
    """SLSQP on J/J(a0) under c ≤ −margin in the scaled variables z. The answer is SLSQP's last
    iterate if every c_i ≤ 0 there as measured; else the run of lowest J among all those SLSQP
    made (iterates and finite-difference points) with every c_i ≤ 0 — each is a real
    closed-loop step, so a solver that stops infeasible or early still yields a checked point;
    if none beats a0, a0 is kept."""
    from scipy.optimize import minimize

    p = Problem6(setup, opts.mu, opts.omega_hat, opts.start)
    a_start = np.array(opts.a0, float) if opts.a0 is not None else original_a(setup)
    sz = z_scale(setup.theta1d)
    r0 = p.eval(a_start)
    scale = np.array([setup.y_tol if v is None else v for v in C_SCALE])

    def a_of(z):
        return np.asarray(z, float) / sz

    def grads(z):
        base = p.eval(a_of(z))
        dJ, dc = np.zeros(8), np.zeros((4, 8))
        for i in range(8):
            zi = np.array(z, float)
            zi[i] += opts.fd_step
            ri = p.eval(a_of(zi))
            dJ[i] = (ri["J"] - base["J"]) / opts.fd_step
            dc[:, i] = (np.array(ri["c"]) - base["c"]) / opts.fd_step
        return dJ, dc

    history: list[list[float]] = []

    def record(z):
        r = p.eval(a_of(z))
        history.append([r["J"], max(r["c"])])

    cons = {"type": "ineq", "fun": lambda z: -(np.array(p.eval(a_of(z))["c"]) / scale + MARGIN),
            "jac": lambda z: -grads(z)[1] / scale[:, None]}
    t0 = time.perf_counter()
    res = minimize(lambda z: p.eval(a_of(z))["J"] / r0["J"], a_start * sz, method="SLSQP",
                   jac=lambda z: grads(z)[0] / r0["J"], constraints=[cons], callback=record,
                   options={"maxiter": opts.maxiter, "ftol": opts.ftol})
    solver_s = time.perf_counter() - t0
    a_end = a_of(res.x)
    r_end = p.eval(a_end)
    if max(r_end["c"]) <= 0 and r_end["J"] < r0["J"]:
        a1, r1, chosen = a_end, r_end, "last iterate"
    else:
        best = min(((k, r) for k, r in p._cache.items()
                    if max(r["c"]) <= 0 and r["J"] < r0["J"]),
                   key=lambda kr: kr[1]["J"], default=None)
        if best is None:
            a1, r1, chosen = a_start, r0, "start (no feasible run below J(a0))"
        else:
            a1, r1, chosen = np.array(best[0]), best[1], "lowest-J feasible run"
    out = {"before": _point(r0, a_start), "after": _point(r1, a1),
           "iterations": int(res.nit), "converged": bool(res.success),
           "solver": str(res.message), "chosen": chosen, "runs": p.runs,
           "solver_wall_s": round(solver_s, 1), "history": history,
           "mu": opts.mu, "omega_hat": opts.omega_hat, "start": opts.start,
           "ftol": opts.ftol, "fd_step": opts.fd_step, "paper": PAPER}
    if with_fixed_point:
        out["fixed_point_before"] = fixed_point(p, a_start, opts.omega_min, opts.omega_max)
        out["fixed_point"] = fixed_point(p, a1, opts.omega_min, opts.omega_max)
    return out


def load(path: str, sets: list[str]) -> tuple[Setup, Options]:
    """The poincare setup (time_limit 2 s: T̂ of eq. 22) and the [optimize] options; bad input
    of both parts is reported together, each problem naming the file and the field."""
    setup, sc, problems = setup_and_scenario(path, sets, {})  # [optimize] checked there too
    if problems:
        raise InputError(problems)
    return replace(setup, time_limit=2.0), Options(**sc.sections.get("optimize", {}))


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("optimize-gait", help="biped: minimise the step energy over the "
                              "output coefficients (eqs. 22-24) under c1-c4",
                              description=__doc__.split("\n")[0])
    p.add_argument("scenario", help="biped scenario TOML (hzd controller; optional [optimize])")
    p.add_argument("--maxiter", type=int, help="SLSQP iterations (default [optimize] or 100)")
    p.add_argument("--evaluate", action="store_true",
                   help="no optimisation: J, c1-c4, peak torque and fixed point at optimize.a0")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one scenario value, e.g. optimize.mu=0.5, "
                        "optimize.start=sigma, optimize.a0=[0.512,0.073,...]")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run_optimize)
    return p


def _finite(o):
    """NaN/inf (a run that fell has no peak torque) as null: --json stays strict JSON."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o


def _fp_text(fp: dict | None) -> str:
    if not fp:
        return "no fixed point in the range"
    return (f"ω* = {fp['omega']:.5f} rad/s, λ′ = {fp['slope']:.4f} "
            f"({'stable' if fp['stable'] else 'unstable'}), period {fp['period_s']:.3f} s, "
            f"peak torque {fp['peak_torque']:.1f} N·m, J = {fp['energy_J']:.1f}")


def run_optimize(args) -> int:
    setup, opts = load(args.scenario, list(args.set or []))
    if args.maxiter is not None:
        if args.maxiter < 1:
            raise InputError("--maxiter: expected a whole number >= 1")
        opts = replace(opts, maxiter=args.maxiter)
    t0 = time.perf_counter()
    res = (evaluate if args.evaluate else optimize)(setup, opts)
    res["wall_s"] = round(time.perf_counter() - t0, 1)
    if args.json:
        print(json.dumps(_finite({"outcome": "passed", "exit_code": 0, **res}), allow_nan=False,
                         default=lambda x: None))
        return 0
    w = sys.stdout.write
    if args.evaluate:
        pt = res["point"]
        w(f"{args.scenario}: a = {pt['a']}, start {res['start']}, mu = {res['mu']}\n")
        lam = "undefined (fell)" if pt["lambda"] is None else f"{pt['lambda']:.4f}"
        w(f"  J = {pt['J']:.1f}, λ(ω̂) = {lam}, c1..c4 = "
          f"{np.round(pt['c'], 5).tolist()}, peak torque {pt['peak_torque']:.1f} N·m\n")
        w(f"  fixed point: {_fp_text(res['fixed_point'])}\n")
        return 0
    b, a = res["before"], res["after"]
    w(f"{args.scenario}: {res['iterations']} SLSQP iterations, {res['runs']} runs, "
      f"{res['wall_s']} s ({res['solver']}; answer: {res['chosen']}); mu = {res['mu']}, "
      f"start {res['start']}\n")
    w(f"  J: {b['J']:.1f} -> {a['J']:.1f}   (paper Table I: 1,360 -> 761)\n")
    w(f"  a1 = {np.round(a['a'][:4], 4).tolist()}   (paper: 0.512 0.073 0.035 -0.819)\n")
    w(f"  a2 = {np.round(a['a'][4:], 4).tolist()}   (paper: -2.27 3.26 3.11 1.89)\n")
    w(f"  c1..c4 = {np.round(a['c'], 6).tolist()} (all <= 0)\n")
    w(f"  peak torque over the step from Δ(σ(ω̂)): {b['peak_torque']:.1f} -> "
      f"{a['peak_torque']:.1f} N·m (paper: ~800 -> 85)\n")
    w(f"  fixed point before: {_fp_text(res.get('fixed_point_before'))}\n")
    w(f"  fixed point after:  {_fp_text(res.get('fixed_point'))} (paper: ≈ 1.56)\n")
    return 0
