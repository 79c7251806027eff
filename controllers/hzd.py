"""The biped's finite-time hybrid-zero-dynamics controller (Grizzle, Abba, Plestan 1999).

Computed torque, eq. (12):  u = (L_gL_f h)⁻¹ (Ψ(h, L_f h) − L_f² h), with Ψ of eqs. (19)–(20)

    Ψ_i = ψ_α(y_i, ε ẏ_i) / ε²,
    ψ_α(x1, x2) = −sign(x2)|x2|^α − sign(φ)|φ|^(α/(2−α)),  φ = x1 + sign(x2)|x2|^(2−α)/(2−α),

for the polynomial outputs of eqs. (23)–(24) (coefficients ``a``, 8 numbers a1_0..a1_3,
a2_0..a2_3); without ``a`` the outputs are eq. (6), i.e. a1 = (θ3d, 0, 0, 0), a2 = 0.
h, L_f h, L_gL_f h and L_f² h are the generated code of ``plant_models/biped/derive.py``
(``biped_numeric.hzd_terms``), from the same sympy model as the FMU.

Inputs: θ1..3 (rad), ω1..3 (rad/s); outputs: u1, u2 (N·m, torques of the FMU), y1, y2 (rad,
the outputs h, for logs and the settling test). The law needs the full state. The biped has no
hardware and no velocity estimator yet, so it reads ω from the plant: that is the
simulation-only shortcut of DESIGN.md, and a scenario must say so (``velocities = "plant"``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plant_models.biped import biped_numeric as gen
from plant_models.biped import derive
from testbench.errors import ComponentError, InputError

from .registry import ControllerContext

_NUMBERS = ("epsilon", "alpha", "theta3d", "theta1d", "torque_limit")


@dataclass(frozen=True)
class HzdConfig:
    epsilon: float = 0.1  # s, settling-time scale of Ψ (§V)
    alpha: float = 0.9  # exponent of ψ_α, in (0, 1) (§V)
    theta3d: float = math.pi / 6  # rad, torso angle of outputs (6)
    theta1d: float | None = None  # rad, impact angle in eq. (24); default: the plant's
    a: tuple[float, ...] | None = None  # eqs. (23)-(24); None: eq. (6)
    torque_limit: float = math.inf  # N·m; the paper does not saturate
    velocities: str = ""  # must be "plant": see the module docstring


def psi_alpha(x1: float, x2: float, alpha: float) -> float:
    """Bhat–Bernstein finite-time feedback for the double integrator, eq. (20)."""
    s2 = math.copysign(abs(x2) ** alpha, x2)
    phi = x1 + math.copysign(abs(x2) ** (2.0 - alpha), x2) / (2.0 - alpha)
    return -s2 - math.copysign(abs(phi) ** (alpha / (2.0 - alpha)), phi)


def _config(ctx: ControllerContext, params: dict) -> HzdConfig:
    fields = HzdConfig.__dataclass_fields__
    problems, kw = [], {}
    for key, value in params.items():
        if key not in fields:
            problems.append(ctx.bad(key, f"one of {sorted(fields)}", key))
        elif key == "velocities":
            if value != "plant":
                problems.append(ctx.bad(key, "'plant' (simulation-only full-state feedback)", value))
            else:
                kw[key] = value
        elif key == "a":
            ok = isinstance(value, list) and len(value) == 8 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
            if ok:
                kw[key] = tuple(float(v) for v in value)
            else:
                problems.append(ctx.bad(key, "a list of 8 numbers a1_0..a1_3, a2_0..a2_3", value))
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            problems.append(ctx.bad(key, "a number", value))
        elif key in ("epsilon", "torque_limit") and not value > 0:
            problems.append(ctx.bad(key, "a number > 0", value))
        elif key == "alpha" and not 0 < value < 1:
            problems.append(ctx.bad(key, "a number in (0, 1)", value))
        elif key == "theta1d" and not 0 < value < math.pi / 2:
            problems.append(ctx.bad(key, "an angle in (0, pi/2) rad", value))
        else:
            kw[key] = float(value)
    if "velocities" not in params:
        problems.append(ctx.bad("velocities", "'plant': the law reads the plant's ω "
                                "(simulation only; say so in the scenario)", None))
    if problems:
        raise InputError(problems)
    return HzdConfig(**kw)


class HzdController:
    """Component: inputs θ1..3, ω1..3; outputs u1, u2 (N·m), y1, y2 (rad)."""

    inputs = ("theta1", "theta2", "theta3", "omega1", "omega2", "omega3")
    outputs = ("u1", "u2", "y1", "y2")

    def __init__(self, name: str, cfg: HzdConfig, theta1d: float, params: dict | None = None):
        self.name = name
        self.cfg = cfg
        a = cfg.a if cfg.a is not None else (cfg.theta3d, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._a = [*a, float(theta1d)]
        self._p = derive.pvec({k: v for k, v in (params or {}).items() if k in derive.PARAMS})
        self._out = np.zeros(4)

    def terms(self, x) -> list[float]:
        """[h1, h2, L_fh1, L_fh2, L_gL_fh (2×2 row-major), L_f²h1, L_f²h2] at x."""
        return gen.hzd_terms(x, self._a, self._p)

    def start(self, t0_ns: int) -> np.ndarray:
        self._out[:] = 0.0
        return self._out.copy()

    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        x = u.tolist()
        y1, y2, dy1, dy2, a11, a12, a21, a22, b1, b2 = gen.hzd_terms(x, self._a, self._p)
        eps, alpha = self.cfg.epsilon, self.cfg.alpha
        v1 = psi_alpha(y1, eps * dy1, alpha) / eps**2 - b1
        v2 = psi_alpha(y2, eps * dy2, alpha) / eps**2 - b2
        det = a11 * a22 - a12 * a21
        u1 = (a22 * v1 - a12 * v2) / det
        u2 = (a11 * v2 - a21 * v1) / det
        if not (math.isfinite(u1) and math.isfinite(u2)):
            raise ComponentError(self.name, f"non-finite torque at t = {t_ns * 1e-9:.6f} s "
                                 f"(det L_gL_fh = {det:g})")
        lim = self.cfg.torque_limit
        out = self._out
        out[0] = min(max(u1, -lim), lim)
        out[1] = min(max(u2, -lim), lim)
        out[2], out[3] = y1, y2
        return out

    def safe_stop(self) -> None:
        self._out[:2] = 0.0

    def close(self) -> None:
        pass


def make_hzd(ctx: ControllerContext, params: dict) -> HzdController:
    cfg = _config(ctx, params)
    theta1d = cfg.theta1d if cfg.theta1d is not None else float(
        ctx.plant_params.get("theta1d", math.pi / 8))
    return HzdController(ctx.name, cfg, theta1d, dict(ctx.plant_params))
