"""``testbench analyze leg``: the leg linearised about an equilibrium (paper §2–3), corrected.

Given θ1o, :func:`analyze_leg` computes

- the equilibrium θ2o, Teq (eqs. 2–3 as corrected in ``plant_models/leg/derive.py``);
- ẋ = A x + B u + E d with x = [θ1−θ1o, θ2−θ2o, ω1, ω2], u = T − Teq, d = [d1, d2]. At an
  equilibrium with ω = 0 the Coriolis terms (quadratic in ω) and τ − G (zero) drop out of the
  Jacobian, so A = [[0, I], [h⁻¹g, 0]], B = [0; h⁻¹(0, 1)ᵀ], E = [0; h⁻¹] with h = H(θo) and
  g = −∂G/∂θ(θo) (the paper's sign: h ẍ − g x = t). Only H and ∂G/∂θ are lambdified; tests
  check the result against ``derive.linearize``'s full symbolic Jacobian;
- A, B, E against central differences of the FMU's model-exchange derivatives
  (:mod:`rigs.leg.analyze_fmu`);
- open-loop poles; G1 = x1/u and G2 = x2/u with zeros, poles, gains and the Freudenberg–Looze
  right-hand side (eq. 10), each checked against the closed form (:mod:`rigs.leg.analyze_tf`);
- eq. (6) h11 g12 − h12 g11 and the ranks of the controllability and observability matrices
  (C = [[1,0,0,0],[0,1,0,0]]);
- the same quantities from the paper's printed formulas, so the errata show as numbers;
- eq. (10) on closed loops (:mod:`rigs.leg.analyze_loop`, which says which S and why): the
  μ controller file (default ``controllers/designs/leg_mu.json``, ``--controller FILE``) on
  the continuous loop and the default LQR design on its sampled loop; LHS, RHS, LHS ≥ RHS.

JSON (``LegAnalysis.to_json()``, ``testbench analyze leg --json``): snake_case names; matrices
are nested lists, row-major; every complex number (poles, zeros) is an ``[re, im]`` pair;
angles carry their unit in the name (``_rad``, ``_deg``), torques are N·m; a quantity that does
not exist (no real RHP zero; no root of eq. 2 as printed) is ``null``. The names are a public
interface (shared/CLI.md): extend, don't rename.

Speed: ``derive()`` costs ~5 s of sympy. H(θ) and ∂G/∂θ are kept in ``build/cache/`` under a
key made of derive.py's source and the sympy version, and lambdified once per process, so a
warm ``testbench analyze leg`` takes about two seconds, mostly imports.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import logging
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from plant_models.leg import derive
from plant_models.leg.linear import from_mechanics
from plant_models.leg.params import plant_sets
from rigs.leg.analyze_fmu import FmuCheck, check_fmu
from rigs.leg.analyze_loop import LoopFL, closed_loop_fl
from rigs.leg.analyze_tf import (C_OUT, STATES, TransferSummary, cpx, frozen,
                                  paper_comparison, siso_summary, table_json)
from testbench.errors import EXIT_CRITERIA, EXIT_PASSED, InputError, Problem

_log = logging.getLogger(__name__)

CACHE_DIR = Path(__file__).resolve().parents[2] / "build" / "cache"
MU_FILE = Path(__file__).resolve().parents[2] / "controllers" / "designs" / "leg_mu.json"


@dataclass(frozen=True)
class LegAnalysis:
    """Everything :func:`analyze_leg` finds; arrays are read-only. SI units, angles in rad."""

    theta1o_rad: float
    theta2o_rad: float
    teq_nm: float
    params: dict[str, float]
    h: np.ndarray              # H(θo), kg·m²
    g: np.ndarray              # −∂G/∂θ(θo), N·m/rad (paper's sign)
    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    open_loop_poles: np.ndarray
    G1: TransferSummary
    G2: TransferSummary
    eq6_value: float           # h11 g12 − h12 g11
    ctrb_rank: int
    obsv_rank: int
    fmu: FmuCheck | None
    paper_printed: dict[str, Any] = field(default_factory=dict)
    paper_corrected: dict[str, Any] = field(default_factory=dict)
    closed_loop_fl: tuple[LoopFL, ...] = ()
    torque_limit: dict[str, Any] | None = None  # rigs.leg.analyze_limit.limit_report

    @property
    def fmu_matches(self) -> bool | None:
        return None if self.fmu is None else self.fmu.matches

    @property
    def self_consistent(self) -> bool:
        """State space = closed form for G1 and G2, and (when checked) the FMU agrees."""
        return (self.G1.closed_form_matches and self.G2.closed_form_matches
                and self.fmu_matches is not False)

    def to_json(self) -> dict[str, Any]:
        return {
            "model": "leg",
            "complex_format": "[re, im]",
            "parameters": dict(self.params),
            "equilibrium": {
                "theta1o_rad": self.theta1o_rad, "theta1o_deg": math.degrees(self.theta1o_rad),
                "theta2o_rad": self.theta2o_rad, "theta2o_deg": math.degrees(self.theta2o_rad),
                "teq_nm": self.teq_nm},
            "states": list(STATES), "input": "tau_knee", "disturbances": ["d1", "d2"],
            "h": self.h.tolist(), "g": self.g.tolist(), "delta": float(np.linalg.det(self.h)),
            "A": self.A.tolist(), "B": self.B.tolist(), "E": self.E.tolist(),
            "open_loop_poles": [cpx(p) for p in self.open_loop_poles],
            "transfer_functions": {"G1": self.G1.to_json(), "G2": self.G2.to_json()},
            "controllability": {"eq6_value": self.eq6_value, "rank": self.ctrb_rank,
                                "controllable": self.ctrb_rank == 4},
            "observability": {"C": C_OUT.tolist(), "rank": self.obsv_rank,
                              "observable": self.obsv_rank == 4},
            "fmu_check": None if self.fmu is None else self.fmu.to_json(),
            "self_consistent": self.self_consistent,
            "paper_printed": table_json(self.paper_printed),
            "paper_corrected": table_json(self.paper_corrected),
            "closed_loop_fl": [c.to_json() for c in self.closed_loop_fl],
            "torque_limit": self.torque_limit,
        }


# ---------------------------------------------------------------- input checks


def equilibrium_ranges_deg(params: dict | None = None, side: int = derive.SIDE):
    """The θ1o intervals (deg) where eq. (2) corrected has a root, one about +90°, one about −90°.

    G1 = 0 needs |a cos θ1o − side·b sin θ1o| ≤ M2 Lc2 with a = M1 Lc1y + M2 L1, b = M1 Lc1x;
    the left side is R|cos(θ1o + φ)|, R = hypot(a, b), φ = atan2(side·b, a).
    """
    p = dict(derive.PARAMS, **(params or {}))
    a, b = p["M1"] * p["Lc1y"] + p["M2"] * p["L1"], p["M1"] * p["Lc1x"]
    k = p["M2"] * p["Lc2"] / math.hypot(a, b)
    if k >= 1:
        return [(-180.0, 180.0)]
    phi = math.atan2(side * b, a)
    lo, hi = math.acos(k), math.acos(-k)  # cos(θ1o + φ) ∈ [−k, k]: θ1o + φ ∈ ±[lo, hi]
    return [(math.degrees(lo - phi), math.degrees(hi - phi)),
            (math.degrees(-hi - phi), math.degrees(-lo - phi))]


def bad_theta(value: Any, params: dict | None = None) -> InputError:
    spans = " or ".join(f"{lo:.2f}..{hi:.2f}" for lo, hi in equilibrium_ranges_deg(params))
    return InputError(Problem(
        "--theta1-deg", "", f"an angle with an equilibrium (centre of mass over the pivot): "
        f"a number of degrees in {spans}", repr(value)))


def _check_params(params: dict | None) -> dict[str, float]:
    p = dict(derive.PARAMS)
    problems = []
    for k, v in (params or {}).items():
        if k not in p:
            problems.append(Problem("params", k, f"one of {', '.join(derive.PARAM_NAMES)}",
                                    "unknown name"))
            continue
        try:
            p[k] = float(v)
        except (TypeError, ValueError):
            p[k] = math.nan
        if not math.isfinite(p[k]):
            problems.append(Problem("params", k, "a finite number", repr(v)))
    if problems:
        raise InputError(problems)
    return p


# ---------------------------------------------------------------- the symbolic model


def _symbolic_H_dG():
    """(H(θ), ∂G/∂θ) of derive(), through the disk cache (see the module docstring)."""
    import sympy as sp

    theta = (derive.th1, derive.th2)
    key = hashlib.sha256(Path(derive.__file__).read_bytes() + sp.__version__.encode())
    path = CACHE_DIR / f"leg_H_dG_{key.hexdigest()[:16]}.txt"
    try:
        H, dG = (sp.sympify(line) for line in path.read_text().splitlines())
        if H.shape == dG.shape == (2, 2) and H.free_symbols <= {*theta, *derive.P.values()}:
            return H, dG
    except (OSError, ValueError, SyntaxError, TypeError, AttributeError, sp.SympifyError):
        pass
    eqs = derive.derive()
    H, dG = eqs.H, eqs.G.jacobian(theta)
    tmp = None
    try:
        CACHE_DIR.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=CACHE_DIR, suffix=".tmp")
        with os.fdopen(fd, "w") as f:
            f.write(f"{sp.srepr(H)}\n{sp.srepr(dG)}\n")
        os.replace(tmp, path)  # atomic: a concurrent reader sees the old file or the new one
    except OSError:  # a read-only tree just means no cache
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
    return H, dG


@functools.lru_cache(maxsize=1)
def _model_functions():
    """(H(θ, p), ∂G/∂θ(θ, p)) as numpy functions, once per process."""
    import sympy as sp

    H, dG = _symbolic_H_dG()
    args = ((derive.th1, derive.th2), tuple(derive.P[k] for k in derive.PARAM_NAMES))
    return sp.lambdify(args, H, "numpy"), sp.lambdify(args, dG, "numpy")


def linear_model(theta1o: float, params: dict[str, float]):
    """(θ2o, Teq, h, g, A, B, E) at θ1o (rad): H and ∂G/∂θ from derive() here, the structure
    ``plant_models/leg/linear.from_mechanics`` (the module docstring)."""
    try:
        th2o, teq = derive.equilibrium(theta1o, params)
    except ValueError as e:
        raise bad_theta(math.degrees(theta1o), params) from e
    H, dG = _model_functions()
    pv = [params[k] for k in derive.PARAM_NAMES]
    h = np.array(H((theta1o, th2o), pv), dtype=float)
    g = -np.array(dG((theta1o, th2o), pv), dtype=float)
    A, B, E = from_mechanics(h, g)
    return th2o, teq, h, g, A, B, E


def analyze_leg(theta1o_deg: float = 90.0, params: dict | None = None,
                fmu_path: str | Path | None = None, check_fmu_derivatives: bool = True,
                controller_file: str | Path | None = MU_FILE) -> LegAnalysis:
    """Everything §2–3 of the paper states about the leg at θ1o (degrees), corrected.

    ``params`` override derive.PARAMS by name. ``fmu_path`` None: build/fmus/Leg.fmu, built
    first if stale. ``check_fmu_derivatives=False`` skips the FMU (``fmu`` is then None).
    ``controller_file``: the μ controller whose closed loop eq. (10) is evaluated on (None:
    LQR only). Raises InputError for a θ1o without an equilibrium, unknown / non-numeric
    parameters, or a bad controller file; ComponentError if the FMU fails an FMI call.
    """
    p = _check_params(params)
    try:
        deg = float(theta1o_deg)
    except (TypeError, ValueError) as e:
        raise bad_theta(theta1o_deg, p) from e
    if not math.isfinite(deg):
        raise bad_theta(theta1o_deg, p)
    theta1o = math.radians(deg)
    th2o, teq, h, g, A, B, E = linear_model(theta1o, p)

    import control

    G1, G2 = siso_summary("G1", 0, A, B, h, g), siso_summary("G2", 1, A, B, h, g)
    eq6 = float(h[0, 0] * g[0, 1] - h[0, 1] * g[0, 0])
    printed, corrected = paper_comparison(theta1o, th2o, p, A, h, eq6, G1, G2)
    loops = tuple(closed_loop_fl(theta1o, p, A, B, G1, controller_file))
    limits = torque_limit_report(theta1o, p, teq, A, B, E, controller_file)
    fmu = None
    if check_fmu_derivatives:
        if fmu_path is None:
            from plant_models.build import ensure_built

            fmu_path = ensure_built()["Leg"]
        fmu = check_fmu(Path(fmu_path), p, np.array([theta1o, th2o, 0.0, 0.0]),
                        np.array([teq, 0.0, 0.0]), A, np.hstack([B, E]))
    return LegAnalysis(
        theta1o_rad=theta1o, theta2o_rad=float(th2o), teq_nm=float(teq), params=p,
        h=frozen(h), g=frozen(g), A=frozen(A), B=frozen(B), E=frozen(E),
        open_loop_poles=frozen(np.sort_complex(np.linalg.eigvals(A).astype(complex))),
        G1=G1, G2=G2, eq6_value=eq6,
        ctrb_rank=int(np.linalg.matrix_rank(control.ctrb(A, B))),
        obsv_rank=int(np.linalg.matrix_rank(control.obsv(A, C_OUT))),
        fmu=fmu, paper_printed=printed, paper_corrected=corrected, closed_loop_fl=loops,
        torque_limit=limits)


def torque_limit_report(theta1o: float, p: dict[str, float], teq: float, A, B, E,
                        controller_file: str | Path | None) -> dict[str, Any]:
    """rigs.leg.analyze_limit on the μ file (Tustin at the leg scenarios' 1 ms, as
    controllers/mu.py runs it; skipped when designed for another θ1o) and the default LQR."""
    from controllers import lqr, mu
    from rigs.leg.analyze_limit import LinearLeg, limit_report
    from rigs.leg.analyze_loop import LQR_PERIOD_S, lqr_controller

    Ts = LQR_PERIOD_S
    loops: dict[str, tuple] = {}
    if controller_file is not None:
        f = mu.load(controller_file)
        if abs(f.theta1o - theta1o) <= 1e-6:
            loops["mu"] = mu.tustin(f.A, f.B, f.C, f.D, Ts)
    loops["lqr"] = lqr_controller(lqr.design(theta1o, Ts, lqr.LqrConfig(), p))
    return limit_report(LinearLeg.at(A, B, E, teq), loops, Ts)


# ---------------------------------------------------------------- CLI glue


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``analyze`` on the CLI's subparsers; the handler is ``args.func``."""
    parser = subparsers.add_parser(
        "analyze", help="linearise a plant at an equilibrium: poles, zeros, limits (paper §2–3)",
        description="Linearise the leg at the equilibrium for θ1o and report A, B, E, poles, "
                    "zeros and gains of G1 = θ1/u and G2 = θ2/u, controllability (eq. 6), "
                    "observability, the Freudenberg–Looze bound (eq. 10) and its left side on "
                    "the closed loop of the μ controller file and of the default LQR design, a "
                    "finite-difference check against the FMU, and what the paper's printed "
                    "formulas give. "
                    "Exit 0; 1 if a self-check fails (FMU or closed form); 2 on bad input.")
    parser.add_argument("model", choices=("leg",), help="the plant")
    # a string, so a bad value becomes InputError (exit 2 with a Problem), not an argparse usage
    parser.add_argument("--theta1-deg", metavar="DEG", default="90",
                        help="equilibrium angle of link 1 from the horizontal, degrees (default 90)")
    parser.add_argument("--controller", metavar="FILE", default=str(MU_FILE),
                        help="μ controller file (format leg-mu-controller) whose closed loop "
                             "eq. (10) is evaluated on (default controllers/designs/leg_mu.json)")
    parser.add_argument("--set", action="append", default=[], metavar="plant.P=VALUE",
                        help="analyse a changed leg: physical parameter P of "
                             "plant_models/leg/derive.py, e.g. plant.M1=18.2; repeatable")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object with every quantity by name")
    parser.set_defaults(func=run_analyze)
    return parser


def run_analyze(args: argparse.Namespace) -> int:
    value = args.theta1_deg
    params = plant_sets(getattr(args, "set", []))
    try:
        deg = float(value)
    except (TypeError, ValueError) as e:
        raise bad_theta(value, params) from e
    result = analyze_leg(deg, params, controller_file=getattr(args, "controller", MU_FILE))
    code = EXIT_PASSED if result.self_consistent else EXIT_CRITERIA
    if args.json:  # the CLI's envelope: outcome, exit_code (../shared/CLI.md)
        print(json.dumps({"outcome": "passed" if code == EXIT_PASSED else "criteria_failed",
                          "exit_code": code, **result.to_json()}, indent=2, allow_nan=False))
    else:
        from rigs.leg.analyze_report import render

        render(result)
    if not result.self_consistent:
        _log.error("analyze: a self-check failed (see fmu_check / closed_form_matches)")
    return code
