"""The biped's finite-time hybrid-zero-dynamics controller (Grizzle, Abba, Plestan 1999).

Computed torque, eq. (12):  u = (L_gL_f h)⁻¹ (Ψ(h, L_f h) − L_f² h), with Ψ of eqs. (19)–(20)

    Ψ_i = ψ_α(y_i, ε ẏ_i) / ε²,
    ψ_α(x1, x2) = −sign(x2)|x2|^α − sign(φ)|φ|^(α/(2−α)),  φ = x1 + sign(x2)|x2|^(2−α)/(2−α),

for the polynomial outputs of eqs. (23)–(24) (coefficients ``a``, 8 numbers a1_0..a1_3,
a2_0..a2_3); without ``a`` the outputs are eq. (6), i.e. a1 = (θ3d, 0, 0, 0), a2 = 0.
h, L_f h, L_gL_f h and L_f² h are the generated code of ``plant_models/biped/derive.py``
(``biped_numeric.hzd_terms``), from the same sympy model as the FMU.

Inputs: θ1..3 (rad); outputs: u1, u2 (N·m, torques of the FMU), y1, y2 (rad, the outputs h,
for logs and the settling test), w1..w3 (rad/s, the velocity estimate the law used). The law
needs the full state; ``velocities`` says where ω comes from:

- ``"observer"`` (default): a model-based observer from the angles alone (DESIGN.md, "What a
  controller may see"). Per controller sample T: predict (θ̂, ω̂) with the generated model
  (θ̈ = D⁻¹(Bu − Cω − G), u the torque held since the last sample, one Taylor step of order 2),
  then correct with the measured angles, e = θ − θ̂⁻: θ̂ = θ̂⁻ + k1 e, ω̂ = ω̂⁻ + k2 e, with
  k1 = 1 − p², k2 = (1 − p)²/T, which puts both poles of each axis' error dynamics at z = p
  (``observer_pole``, default 0.5: the angles here are exact, 0 would be deadbeat; 0.5 keeps
  room for encoder quantisation at ~3.5 krad/s bandwidth at 5 kHz). An impact shows as a jump
  of the measured angles onto the swapped prediction (|θ1 − θ̂2⁻| small while |θ1 − θ̂1⁻| >
  0.2 rad): the observer then maps its prediction through the impact model (derive.impact,
  angular momentum, legs swapped) and restarts its correction from there. At the first sample
  ω̂ = 0 and the torque is held at 0 for ``warmup`` samples (default 4, 0.8 ms at 5 kHz).
- ``"plant"``: reads ω1..3 from the plant FMU (inputs omega1..3). SIMULATION ONLY: the
  paper's full-state feedback, which a real robot cannot run; a scenario must ask for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plant_models.biped import biped_numeric as gen
from plant_models.biped import derive
from testbench.errors import ComponentError, InputError

from . import hzd_native as hn
from .registry import ControllerContext

_NUMBERS = ("epsilon", "alpha", "theta3d", "theta1d", "torque_limit", "observer_pole", "warmup")
VELOCITIES = ("observer", "plant")


@dataclass(frozen=True)
class HzdConfig:
    epsilon: float = 0.1  # s, settling-time scale of Ψ (§V)
    alpha: float = 0.9  # exponent of ψ_α, in (0, 1) (§V)
    theta3d: float = math.pi / 6  # rad, torso angle of outputs (6)
    theta1d: float | None = None  # rad, impact angle in eq. (24); default: the plant's
    a: tuple[float, ...] | None = None  # eqs. (23)-(24); None: eq. (6)
    torque_limit: float = math.inf  # N·m; the paper does not saturate
    velocities: str = "observer"  # "observer" | "plant" (simulation only): see the docstring
    observer_pole: float = 0.5  # z-plane pole of the observer error, in [0, 1)
    warmup: int = 4  # controller samples with u = 0 while the observer starts


def psi_alpha(x1: float, x2: float, alpha: float) -> float:
    """Bhat–Bernstein finite-time feedback for the double integrator, eq. (20)."""
    s2 = math.copysign(abs(x2) ** alpha, x2)
    phi = x1 + math.copysign(abs(x2) ** (2.0 - alpha), x2) / (2.0 - alpha)
    return -s2 - math.copysign(abs(phi) ** (alpha / (2.0 - alpha)), phi)


def _solve3(d: list[float], b: list[float]) -> list[float]:
    """D⁻¹b for a symmetric positive definite 3×3 D (row-major), by cofactors: ~20× cheaper
    than numpy for one small system per controller sample."""
    c00 = d[4] * d[8] - d[5] * d[7]
    c01 = d[5] * d[6] - d[3] * d[8]
    c02 = d[3] * d[7] - d[4] * d[6]
    det = d[0] * c00 + d[1] * c01 + d[2] * c02
    c10 = d[2] * d[7] - d[1] * d[8]
    c11 = d[0] * d[8] - d[2] * d[6]
    c12 = d[1] * d[6] - d[0] * d[7]
    c20 = d[1] * d[5] - d[2] * d[4]
    c21 = d[2] * d[3] - d[0] * d[5]
    c22 = d[0] * d[4] - d[1] * d[3]
    return [(c00 * b[0] + c10 * b[1] + c20 * b[2]) / det,
            (c01 * b[0] + c11 * b[1] + c21 * b[2]) / det,
            (c02 * b[0] + c12 * b[1] + c22 * b[2]) / det]


def _config(ctx: ControllerContext, params: dict) -> HzdConfig:
    fields = HzdConfig.__dataclass_fields__
    problems, kw = [], {}
    for key, value in params.items():
        if key not in fields:
            problems.append(ctx.bad(key, f"one of {sorted(fields)}", key))
        elif key == "velocities":
            if value not in VELOCITIES:
                problems.append(ctx.bad(key, "'observer' (estimate ω from the angles) or "
                                        "'plant' (simulation-only full-state feedback)", value))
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
        elif key == "observer_pole" and not 0 <= value < 1:
            problems.append(ctx.bad(key, "a number in [0, 1)", value))
        elif key == "warmup" and (int(value) != value or value < 0):
            problems.append(ctx.bad(key, "a whole number >= 0", value))
        else:
            kw[key] = int(value) if key == "warmup" else float(value)
    if problems:
        raise InputError(problems)
    return HzdConfig(**kw)


class HzdController:
    """Component: inputs θ1..3 (and ω1..3 with ``velocities = "plant"``); outputs u1, u2
    (N·m), y1, y2 (rad), w1..w3 (rad/s, the ω the law used)."""

    outputs = ("u1", "u2", "y1", "y2", "w1", "w2", "w3")

    def __init__(self, name: str, cfg: HzdConfig, theta1d: float, params: dict | None = None,
                 native: bool = True):
        self.name = name
        self.cfg = cfg
        self.inputs = ("theta1", "theta2", "theta3") + (
            ("omega1", "omega2", "omega3") if cfg.velocities == "plant" else ())
        a = cfg.a if cfg.a is not None else (cfg.theta3d, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._a = [*a, float(theta1d)]
        self._phys = {k: float(v) for k, v in (params or {}).items() if k in derive.PARAMS}
        self._p = derive.pvec(self._phys)
        # the compiled step's state vector (controllers/hzd_native.py); the outputs are a view
        s = self._s = np.zeros(hn.SIZE)
        s[hn.A:hn.A + 9], s[hn.P:hn.P + 6] = self._a, self._p
        s[hn.EPS], s[hn.ALPHA], s[hn.LIM] = cfg.epsilon, cfg.alpha, cfg.torque_limit
        s[hn.POLE], s[hn.WARMUP] = cfg.observer_pole, cfg.warmup
        s[hn.PLANT] = 0.0 if cfg.velocities == "observer" else 1.0
        self._out = s[hn.OUT:hn.OUT + 7]
        self._n_in = len(self.inputs)
        self._fn = hn.library() if native else None
        self._sp = s.ctypes.data
        self._xh: list[float] | None = None  # observer state θ̂, ω̂
        self._u = [0.0, 0.0]  # torque held since the last sample
        self._k = 0
        self.impacts_seen = 0

    def _estimate(self, th: list[float], T: float) -> list[float]:
        """The observer: predict over T with the model and the held torque, then correct."""
        if self._xh is None:
            self._xh = [*th, 0.0, 0.0, 0.0]
            return self._xh
        xh = self._xh
        acc = _solve3(gen.mass(xh, self._p), gen.bias(xh, self._u, self._p))
        pred = [xh[i] + T * xh[3 + i] + 0.5 * T * T * acc[i] for i in range(3)]
        pred += [xh[3 + i] + T * acc[i] for i in range(3)]
        if abs(th[0] - pred[0]) > 0.2 and abs(th[0] - pred[1]) < 0.2:  # impact: legs swapped
            pred = list(derive.impact(np.array(pred), self._phys)["x_plus"])
            self.impacts_seen += 1
        p = self.cfg.observer_pole
        k1, k2 = 1.0 - p * p, (1.0 - p) ** 2 / T
        for i in range(3):
            e = th[i] - pred[i]
            pred[i] += k1 * e
            pred[3 + i] += k2 * e
        self._xh = pred
        return pred

    def terms(self, x) -> list[float]:
        """[h1, h2, L_fh1, L_fh2, L_gL_fh (2×2 row-major), L_f²h1, L_f²h2] at x."""
        return gen.hzd_terms(x, self._a, self._p)

    def start(self, t0_ns: int) -> np.ndarray:
        self._out[:] = 0.0
        self._xh, self._u, self._k, self.impacts_seen = None, [0.0, 0.0], 0, 0
        self._push()
        return self._out.copy()

    def _push(self) -> None:
        """The Python step's state into the compiled step's vector."""
        s = self._s
        s[hn.HAS] = 0.0 if self._xh is None else 1.0
        if self._xh is not None:
            s[hn.XH:hn.XH + 6] = self._xh
        s[hn.UH:hn.UH + 2] = self._u
        s[hn.K] = self._k

    def _pull(self) -> None:
        """The compiled step's state into the Python step's attributes."""
        s = self._s
        self._xh = s[hn.XH:hn.XH + 6].tolist() if s[hn.HAS] else None
        self._u = s[hn.UH:hn.UH + 2].tolist()
        self._k = int(s[hn.K])

    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        """One sample: compiled (hzd_native: the same operations, the same bits) unless it
        returns 1 (first sample, an impact seen, a non-finite torque), then in Python."""
        fn = self._fn
        if fn is not None:
            s = self._s
            s[hn.IN:hn.IN + self._n_in] = u
            s[hn.T] = dt_ns * 1e-9
            if fn(self._sp) == 0:
                return self._out
            self._pull()
            out = self._step_py(t_ns, dt_ns, u)
            self._push()
            return out
        return self._step_py(t_ns, dt_ns, u)

    def _step_py(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        x = u.tolist()
        if self.cfg.velocities == "observer":
            x = self._estimate(x, dt_ns * 1e-9)
        self._k += 1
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
        warm = self.cfg.velocities == "observer" and self._k <= self.cfg.warmup
        out[0] = 0.0 if warm else min(max(u1, -lim), lim)
        out[1] = 0.0 if warm else min(max(u2, -lim), lim)
        out[2], out[3] = y1, y2
        out[4:7] = x[3:6]
        self._u = [float(out[0]), float(out[1])]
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
