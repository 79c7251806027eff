"""``testbench poincare SCENARIO``: the biped paper's §V procedure, run on the co-simulation master.

For each ω1⁻ of the sweep: start the plant FMU at x⁺ = Δ(σ(ω1⁻)) (σ(ω) = (θ1d, −θ1d, θ3d,
ω, −ω, 0), eq. 5 and §V), run controller + plant on the master (System + Algorithm, the
controller at its own rate) until the FMU reports the next impact, and record
λ(ω1⁻) = ω1 just before it (the FMU's ``omega1_minus``, located inside the step), or why λ is
undefined:

- ``fell``: an angle left (−π, π), or θ1 ran backwards behind its post-impact value;
- ``not_settled``: at the last controller sample before the impact max(|y1|, |y2|) > y_tol;
- ``no_impact``: no impact within ``time_limit`` s.

``y_tol`` defaults to 1e-3 rad. Why: Theorem 1 needs y ≡ 0 at impact, but a sampled
finite-time controller only holds |y| at the level its sample period allows (a few 1e-5 rad at
5 kHz, measured), while a trajectory that has not converged still carries the post-impact
error (order 1e-2 rad or more for ε = 0.1). 1e-3 sits between the two with a decade each side.

Fixed points: sign changes of δλ = λ − ω between consecutive defined samples, refined with
brentq (xtol 1e-6); slope λ′ by a central difference (h = 5e-3); stable iff |λ′| < 1; the
period, peak torque and J = ∫ u1² + u2² dt over the cycle from one more run at the fixed point.

Scenario: [run] (plant, step, stop_time unused), [plant] FMU parameters, [controller]
(``hzd``; rate_hz), [poincare] omega_min, omega_max, points, y_tol, time_limit.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import brentq

from testbench.registry import ControllerContext, resolve
from plant_models.biped import derive

from testbench.algorithm import Algorithm
from testbench.errors import InputError, Problem
from testbench.fmu import FmuComponent
from testbench.fmu_archive import reuse_extractions
from testbench.system import System

from .poincare_plot import figure, plot  # noqa: F401  (--plot; the names were here)

STATES = ("theta1", "theta2", "theta3", "omega1", "omega2", "omega3")


@dataclass(frozen=True)
class Setup:
    fmu: Path
    plant_params: dict
    controller_type: str
    controller_params: dict
    dt_ns: int
    divider: int
    theta1d: float
    theta3d: float
    omega_min: float = 1.0
    omega_max: float = 2.2
    points: int = 61
    y_tol: float = 1e-3
    time_limit: float = 3.0
    source: str = "<scenario>"


@dataclass
class Step:
    """One closed-loop step from Δ(σ(ω))."""

    omega: float
    lam: float | None
    reason: str  # "ok", "fell", "not_settled", "no_impact"
    period_s: float = math.nan
    peak_torque: float = math.nan
    energy_J: float = math.nan
    y_at_impact: float = math.nan
    extra: dict = field(default_factory=dict)


def one_step(s: Setup, omega: float, x_minus: np.ndarray | None = None) -> Step:
    """Run the closed loop on the master from Δ(σ(ω)) until the next impact (from Δ(x_minus)
    if given: rigs/biped/optimize_gait.py starts on the polynomial outputs' manifold). ``extra``
    holds y_half (max |y| at the first sample with θ1 ≥ θ1d/2), force_ratio and swing_foot_vz
    of the impact that ends the step; on no_impact, energy_J is ∫u² over time_limit."""
    reuse_extractions()  # a sweep: the FMU unzipped and loaded once per process
    phys = {k: float(v) for k, v in s.plant_params.items() if k in derive.PARAMS}
    xm = derive.sigma(omega, s.theta1d, s.theta3d) if x_minus is None else x_minus
    xp = derive.impact(xm, phys)["x_plus"]
    params = {**s.plant_params, "theta1d": s.theta1d,
              **{f"{n}_0": float(v) for n, v in zip(STATES, xp)}}
    plant = FmuComponent("plant", s.fmu, params, inputs=("u1", "u2"),
                         outputs=(*STATES, "impacts", "omega1_minus", "t_impact",
                                               "force_ratio", "swing_foot_vz"))
    ctx = ControllerContext("controller", s.dt_ns * s.divider * 1e-9,
                            {**s.plant_params, "theta1d": s.theta1d}, s.source)
    controller = resolve(s.controller_type, s.source)(ctx, dict(s.controller_params))
    conns = [f"plant.{n} -> controller.{n}" for n in controller.inputs]
    conns += ["controller.u1 -> plant.u1", "controller.u2 -> plant.u2"]
    system = System([controller, plant], conns, source=s.source)
    alg = Algorithm(system, s.dt_ns, dividers={"controller": s.divider})
    bus = system.new_bus()
    sl = system.slot
    i_th0, i_th1, i_th2 = (sl[f"plant.{n}"] for n in STATES[:3])
    i_imp, i_wm, i_ti = sl["plant.impacts"], sl["plant.omega1_minus"], sl["plant.t_impact"]
    i_u = [sl["controller.u1"], sl["controller.u2"]]
    i_y = [sl["controller.y1"], sl["controller.y2"]]
    dt = s.dt_ns * 1e-9
    n_max = int(math.ceil(s.time_limit / dt))
    theta1_start = float(xp[0])
    behind, half, pi = theta1_start - 1e-3, 0.5 * s.theta1d, math.pi
    peak, energy = 0.0, 0.0
    i_fr, i_vz = sl["plant.force_ratio"], sl["plant.swing_foot_vz"]
    i_u0, i_u1 = i_u
    y_half = math.nan
    try:
        alg.start(bus, 0)
        for k in range(n_max):
            alg.step(k, bus)
            u1, u2 = bus[i_u0], bus[i_u1]
            peak = max(peak, abs(u1), abs(u2))
            if bus[i_imp] >= 1:
                t_imp = float(bus[i_ti])
                energy += (u1 * u1 + u2 * u2) * (t_imp - k * dt)
                # y as the controller saw it at its last sample before the impact
                y_imp = max(abs(bus[i_y[0]]), abs(bus[i_y[1]]))
                settled = y_imp <= s.y_tol
                lam = float(bus[i_wm])
                return Step(omega, lam if settled else None, "ok" if settled else "not_settled",
                            t_imp, peak, energy, y_imp,
                            {"y_half": y_half, "force_ratio": float(bus[i_fr]),
                             "swing_foot_vz": float(bus[i_vz]), "lam_raw": lam})
            energy += (u1 * u1 + u2 * u2) * dt
            th0 = bus[i_th0]
            if y_half != y_half and th0 >= half:
                y_half = max(abs(bus[i_y[0]]), abs(bus[i_y[1]]))
            # scalar tests, per step (np.any over a fancy-indexed copy cost more than them)
            if (abs(th0) >= pi or abs(bus[i_th1]) >= pi or abs(bus[i_th2]) >= pi
                    or th0 < behind):
                return Step(omega, None, "fell", energy_J=energy, extra={"t": (k + 1) * dt})
        return Step(omega, None, "no_impact", energy_J=energy)
    finally:
        for c in system.components:
            c.safe_stop()
        for c in system.components:
            c.close()


def lam(s: Setup, omega: float) -> float | None:
    return one_step(s, omega).lam


def _point(job: tuple[Setup, float]) -> Step:
    """One sweep point, for testbench.sweep.run_all (a pool worker)."""
    return one_step(*job)


def _root(job: tuple[Setup, Step, Step]) -> tuple[float, dict[float, Step]]:
    """ω* in the bracket (a, b) of two sweep samples where δλ changes sign, by brentq (xtol
    1e-6), and every step it ran, by ω. brentq's first two evaluations are the bracket's ends,
    whose steps the sweep already ran: they are taken from it (the same run, deterministic)."""
    s, a, b = job
    ran = {a.omega: a, b.omega: b}

    def f(w):
        st = ran.get(w)
        if st is None:
            st = ran[w] = one_step(s, w)
        if st.lam is None:
            raise ValueError(f"lambda undefined at {w} inside a defined bracket")
        return st.lam - w

    w = a.omega if a.lam - a.omega == 0 else brentq(f, a.omega, b.omega, xtol=1e-6)
    return w, ran


def fixed_points(s: Setup, samples: list[Step], workers: int = 1) -> list[dict]:
    """Each sign change of δλ refined (brentq inside one bracket is sequential; brackets, and
    the runs per fixed point that brentq did not already make, go over ``workers``
    processes)."""
    from testbench.sweep import run_all

    brackets = []
    for a, b in zip(samples, samples[1:]):
        if a.lam is None or b.lam is None:
            continue
        da, db = a.lam - a.omega, b.lam - b.omega
        if da == 0 or da * db < 0:
            brackets.append((s, a, b))
    roots = (run_all(_root, brackets, workers) if len(brackets) > 1 else
             [_root(j) for j in brackets])
    h = 5e-3
    wanted = [w + d for w, _ in roots for d in (h, -h, 0.0)]
    known = {}
    for _, ran in roots:
        known.update(ran)
    todo = [w for w in dict.fromkeys(wanted) if w not in known]
    known.update(zip(todo, run_all(_point, [(s, w) for w in todo], workers)))
    out = []
    for w, _ in roots:
        lp, lm, st = known[w + h].lam, known[w - h].lam, known[w + 0.0]
        slope = (lp - lm) / (2 * h) if lp is not None and lm is not None else math.nan
        out.append({"omega": w, "slope": slope, "stable": bool(abs(slope) < 1),
                    "period_s": st.period_s, "peak_torque": st.peak_torque,
                    "energy_J": st.energy_J})
    return out


# ----------------------------------------------------------------- scenario and CLI


def load_setup(path: str, sets: list[str], overrides: dict) -> Setup:
    """The scenario through the shared loader (run, plant, controller, --set), plus [poincare]."""
    setup, _, problems = setup_and_scenario(path, sets, overrides)
    if problems:
        raise InputError(problems)
    return setup


def setup_and_scenario(path: str, sets: list[str], overrides: dict):
    """(Setup or None, the Scenario, problems): the scenario is read once, its sections
    (``sc.sections["poincare"]``, ``["optimize"]``) with ``--set`` applied by the loader;
    InputError if the scenario itself is bad input."""
    from testbench.scenario import load_scenario

    sc = load_scenario(path, sets)  # [poincare], plant.theta1d, controller.epsilon checked
    vals = dict(sc.sections.get("poincare", {}))
    given = {k: v for k, v in overrides.items() if v is not None}
    problems = []
    if given:  # the CLI's flags over the section: checked again, reported against the flag
        from testbench.fields import Checker

        from rigs.biped.sections import check_poincare, rate_limit

        c = Checker(path)
        vals = check_poincare(c.table({**vals, **given}, "poincare", None),
                              rate_limit(sc.plant_params))
        flags = {f"poincare.{k}": "--" + k.replace("_", "-") for k in given}
        problems = [replace(p, file=flags[p.field]) if p.field in flags else p
                    for p in c.problems]
    theta1d = float(sc.plant_params.get("theta1d", math.pi / 8))
    ctl = dict(sc.controller.params)
    if problems:
        return None, sc, problems
    setup = Setup(sc.run.plant_path, dict(sc.plant_params), sc.controller.type, ctl,
                  sc.run.dt_ns, sc.controller.divider, theta1d,
                  float(ctl.get("theta3d", math.pi / 6)), source=path, **vals)
    # build the controller once, so its own parameter checks report as bad input
    ctx = ControllerContext("controller", setup.dt_ns * setup.divider * 1e-9,
                            {**setup.plant_params, "theta1d": theta1d}, path)
    try:
        resolve(setup.controller_type, path)(ctx, dict(ctl))
    except InputError as e:
        return None, sc, list(e.problems)
    return setup, sc, []


def sweep(s: Setup, progress: bool = False, workers: int = 1) -> dict:
    """λ at ``s.points`` values of ω1⁻ and the fixed points, over ``workers`` processes
    (1: in this process; testbench.sweep's kept pool otherwise). Every point is an
    independent run, so the result does not depend on ``workers``."""
    from testbench.sweep import pool, run_all

    omegas = np.linspace(s.omega_min, s.omega_max, s.points)
    if workers > 1:
        pool(workers, lambda: _warm(s))  # forked before the progress bar's thread starts
    bar = None
    if progress:
        from rich.progress import Progress

        bar = Progress(transient=True)
        task = bar.add_task("poincare sweep", total=len(omegas))
        bar.start()
    try:
        samples = run_all(_point, [(s, float(w)) for w in omegas], workers,
                          on_done=(lambda _r: bar.update(task, advance=1)) if bar else None)
    finally:
        if bar:
            bar.stop()
    defined = [x.omega for x in samples if x.lam is not None]
    fps = fixed_points(s, samples, workers)
    return {"samples": [[x.omega, x.lam, x.reason] for x in samples],
            "domain": [min(defined), max(defined)] if defined else None,
            "fixed_points": fps, "_steps": samples}


def _warm(s: Setup) -> None:
    """Imports and the checked FMU in this process, before a pool forks (testbench.sweep)."""
    one_step(replace(s, time_limit=s.dt_ns * 1e-9), s.omega_min)


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("poincare", help="biped: Poincaré map λ(ω1⁻), fixed points, stability",
                              description=__doc__.split("\n")[0])
    p.add_argument("scenario", help="scenario TOML file (biped, hzd controller, [poincare])")
    p.add_argument("--omega-min", type=float, help="lower end of the ω1⁻ sweep, rad/s")
    p.add_argument("--omega-max", type=float, help="upper end of the ω1⁻ sweep, rad/s")
    p.add_argument("--points", type=int, help="number of sweep points")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one scenario value, e.g. controller.theta3d=0.2618")
    p.add_argument("--plot", metavar="PNG", help="draw λ and δλ (paper Fig. 2)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--workers", type=int, default=None,
                   help="processes for the sweep's points (default os.cpu_count(); 1: none)")
    p.set_defaults(func=run_poincare)
    return p


def run_poincare(args: argparse.Namespace) -> int:
    setup = load_setup(args.scenario, list(args.set or []),
                       {"omega_min": args.omega_min, "omega_max": args.omega_max,
                        "points": args.points})
    if args.workers is not None and args.workers < 1:
        raise InputError(Problem("--workers", "", "a whole number >= 1", repr(args.workers)))
    t0 = time.perf_counter()
    res = sweep(setup, progress=not args.quiet and sys.stderr.isatty(),
                workers=args.workers or os.cpu_count() or 1)
    wall = time.perf_counter() - t0
    res.pop("_steps")
    if args.plot:
        plot(res, args.plot)
    if args.json:
        print(json.dumps({"outcome": "passed", "exit_code": 0, **res}, allow_nan=False,
                         default=lambda o: None))
    else:
        print(f"{args.scenario}: {len(res['samples'])} points in {wall:.1f} s; "
              f"λ defined on {res['domain']}", file=sys.stderr)
        for w, v, why in res["samples"]:
            print(f"  ω1⁻ = {w:.4f}  λ = {'%.5f' % v if v is not None else '—':>8}  {why}")
        for fp in res["fixed_points"]:
            print(f"fixed point ω* = {fp['omega']:.5f} rad/s, λ′ = {fp['slope']:.4f} "
                  f"({'stable' if fp['stable'] else 'unstable'}), period {fp['period_s']:.4f} s, "
                  f"peak torque {fp['peak_torque']:.1f} N·m, J = {fp['energy_J']:.1f}")
        if not res["fixed_points"]:
            print("no fixed point in the range")
    return 0
