"""The biped's own scenario sections ``[walk]``, ``[poincare]`` and ``[optimize]``, checked.

Parsed once by the scenario loader (testbench/scenario.py calls :func:`parse` through
rigs/biped/__init__.py with the raw TOML, ``--set`` already applied, and its
:class:`~testbench.fields.Checker`), so every problem of a biped scenario is reported at once,
each naming the file (or ``--set``) and the field. The checked values land in
``Scenario.sections`` as plain dicts of the keys given (``sc.walk``, ``sc.poincare``,
``sc.optimize``); their users fill in the defaults (:class:`rigs.biped.assemble.Walk`,
:class:`rigs.biped.poincare.Setup`, :class:`Options`). The poincare CLI's ``--omega-min``,
``--omega-max`` and ``--points`` are checked by :func:`check_poincare` again after they are
applied. Also checked here, for every biped scenario: ``[plant] theta1d`` and
``[controller] epsilon``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

from testbench.fields import Checker, Table, show

WALK_KEYS = ("omega_start", "theta3_offset", "steps", "tol", "bracket")
POINCARE_KEYS = ("omega_min", "omega_max", "points", "y_tol", "time_limit")
POINCARE_OMEGA = (1.0, 2.2)  # rad/s: the sweep's defaults (rigs/biped/poincare.py, Setup)
Start = Literal["zero_dynamics", "sigma"]
STARTS = ("zero_dynamics", "sigma")
NUMBER_KEYS = ("mu", "omega_hat", "maxiter", "ftol", "fd_step", "omega_min", "omega_max")
OPTIMIZE_KEYS = (*NUMBER_KEYS, "start", "a0")
INTERNAL_STEP_S = 1e-4  # the Biped FMU's internal_step start value


@dataclass(frozen=True)
class Options:
    """The [optimize] section with its defaults (rigs/biped/optimize_gait.py)."""

    mu: float = 0.7  # friction coefficient of c3 (the paper gives none)
    omega_hat: float = 1.55  # rad/s, ω̂1⁻ of §VI
    maxiter: int = 100  # SLSQP iterations
    ftol: float = 1e-6  # SLSQP stopping tolerance on J/J(a0)
    fd_step: float = 1e-6  # forward-difference step in the scaled variables z
    omega_min: float = 1.3  # rad/s, bracket searched for the fixed point
    omega_max: float = 1.9
    start: Start = "zero_dynamics"  # x0 = Δ(σ_a(ω̂)), or "sigma": Δ(σ(ω̂)) of §V
    a0: tuple[float, ...] | None = None  # start of the search; None: outputs (6)


def rate_limit(plant_params: dict[str, Any]) -> float:
    """rad/s: 1 / internal_step (the Biped FMU's start value, 1e-4 s, unless [plant] sets it)."""
    h = plant_params.get("internal_step", INTERNAL_STEP_S)
    return 1.0 / (float(h) if isinstance(h, (int, float)) and h > 0 else INTERNAL_STEP_S)


def parse(raw: dict[str, Any], c: Checker) -> dict[str, Any]:
    """{"walk": {...}, "poincare": {...}, "optimize": {...}}: the keys each section gives,
    checked (a bad one is reported to ``c`` and left out)."""
    plant = raw.get("plant") if isinstance(raw.get("plant"), dict) else {}
    ctl = raw.get("controller") if isinstance(raw.get("controller"), dict) else {}
    rate = rate_limit(plant)
    theta1d = plant.get("theta1d", math.pi / 8)
    if _is_number(theta1d) and not 0 < theta1d < math.pi / 2:  # a non-number: [plant]'s check
        c.bad("plant.theta1d", "an angle in (0, pi/2) rad", show(theta1d))
    Table(c, ctl, "controller").number("epsilon", None, gt=0.0)
    return {"walk": _walk(c.table(raw.get("walk", {}), "walk", WALK_KEYS), rate),
            "poincare": check_poincare(c.table(raw.get("poincare", {}), "poincare",
                                               POINCARE_KEYS), rate),
            "optimize": _optimize(c.table(raw.get("optimize", {}), "optimize", OPTIMIZE_KEYS))}


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _given(out: dict[str, Any], key: str, value: Any) -> None:
    if value is not None:
        out[key] = value


def _whole(t: Table, key: str, ge: int) -> int | None:
    """A whole number >= ``ge`` (``20`` or ``20.0``), or None when absent or bad."""
    if key not in t.raw:
        return None
    v = t.raw[key]
    if not (_is_number(v) and math.isfinite(v) and int(v) == v and v >= ge):
        t.checker.bad(t.field(key), f"a whole number >= {ge}", show(v))
        return None
    return int(v)


def _rate(t: Table, key: str, rate: float, why: str) -> float | None:
    """A rate > 0 (rad/s) of at most ``rate``, or None when absent or bad."""
    v = t.number(key, None, gt=0.0)
    if v is not None and v > rate:
        t.checker.bad(t.field(key), f"a rate of at most {rate:g} rad/s (one radian per RK4 "
                      f"sub-step of the Biped FMU{why})", show(t.raw[key]))
        return None
    return v


def _walk(t: Table, rate: float) -> dict[str, Any]:
    out: dict[str, Any] = {}
    _given(out, "omega_start", _rate(t, "omega_start", rate, "'s internal_step, as the leg's "
                                     "start rates: rigs/leg/bounds.py"))
    offset = t.number("theta3_offset", None)
    if offset is not None and abs(offset) > math.pi:
        t.checker.bad(t.field("theta3_offset"), "an angle within ±pi rad (half a turn either "
                      "way)", show(t.raw["theta3_offset"]))
        offset = None
    _given(out, "theta3_offset", offset)
    _given(out, "steps", _whole(t, "steps", 1))
    _given(out, "tol", t.number("tol", None, gt=0.0))
    if "bracket" in t.raw:
        v = t.raw["bracket"]
        if (isinstance(v, list) and len(v) == 2 and all(_is_number(x) and math.isfinite(x)
                                                        for x in v) and 0 < v[0] < v[1]):
            out["bracket"] = (float(v[0]), float(v[1]))
        else:
            t.checker.bad(t.field("bracket"), "[omega_lo, omega_hi] with 0 < omega_lo < "
                          "omega_hi (rad/s)", show(v))
    return out


def check_poincare(t: Table, rate: float) -> dict[str, Any]:
    """The [poincare] keys given, checked (also on the CLI's flags applied over them)."""
    out: dict[str, Any] = {}
    for key in ("omega_min", "omega_max"):
        _given(out, key, _rate(t, key, rate, ""))
    _given(out, "points", _whole(t, "points", 2))
    for key in ("y_tol", "time_limit"):
        _given(out, key, t.number(key, None, gt=0.0))
    lo, hi = out.get("omega_min", POINCARE_OMEGA[0]), out.get("omega_max", POINCARE_OMEGA[1])
    if lo >= hi:
        t.checker.bad(t.field("omega_min"), "omega_min < omega_max", f"{lo} >= {hi}")
    return out


def _optimize(t: Table) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key in NUMBER_KEYS:
        _given(out, key, _whole(t, key, 1) if key == "maxiter" else
               t.number(key, None, gt=0.0))
    start = t.string("start", None)
    if start is not None and start not in STARTS:
        t.checker.bad(t.field("start"), "'zero_dynamics' (Δ(σ_a), on the outputs' manifold) "
                      "or 'sigma' (Δ(σ) of §V)", show(start))
        start = None
    _given(out, "start", start)
    if "a0" in t.raw:
        v = t.raw["a0"]
        if (isinstance(v, list) and len(v) == 8
                and all(_is_number(x) and math.isfinite(x) for x in v)):
            out["a0"] = tuple(float(x) for x in v)
        else:
            t.checker.bad(t.field("a0"), "a list of 8 numbers a1_0..a1_3, a2_0..a2_3", show(v))
    o = Options(**out)
    if o.omega_min >= o.omega_max:
        t.checker.bad(t.field("omega_min"), "omega_min < omega_max",
                      f"{o.omega_min} >= {o.omega_max}")
    return out
