"""Baseline: discrete LQR on the linearised leg, with a Kalman filter for the velocities.

Design (python-control): the continuous linearisation A, B, E at the scenario's equilibrium
(``plant_models/leg/linear.py``) is discretised by zero-order hold at the controller
period Ts; K = dlqr(Ad, Bd, Q, R). The controller sees only the two encoder angles, so the
state is estimated by a steady-state Kalman filter in *current-estimator* form (the estimate
at t_k uses the measurement at t_k): process noise = disturbance torques on both links
(std ``process_std`` N·m through E), measurement noise = encoder quantisation (q²/12) plus
the stated sensor noise.

The filter starts at the first measurement (at rest), not at the equilibrium.

Per step:  x̂ = x̄ + M (y − C x̄);  u = sat(Teq − K x̂);  x̄ ← Ad x̂ + Bd (u − Teq).
The filter is propagated with the *saturated* torque, so saturation never winds it up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plant_models.leg.linear import C as C_MEAS
from plant_models.leg.linear import linear_leg, zoh  # noqa: F401  (zoh: re-exported)
from testbench.errors import ComponentError, InputError, Problem
from testbench.native_blocks import StateSpace, contiguous

from .registry import ControllerContext, theta1o_of


@dataclass(frozen=True)
class LqrConfig:
    # weights on x1, x2 (rad) and x3, x4 (rad/s). Tuned on leg_disturbance(_link2): heavier
    # angle weights than (400, 100, 10, 1) halve the recovery time; the quantisation-driven
    # wander at rest (±0.05° in θ2) hardly depends on Q, it comes from the 0.000125 rad pivot
    # encoder (×4.7 along the equilibrium family)
    q: tuple[float, ...] = (10000.0, 1000.0, 1.0, 1.0)
    r: float = 1.0  # weight on the torque deviation (N·m)
    torque_limit: float = 13.3  # N·m, the paper's W1 low-frequency bound
    # N·m, disturbance level the Kalman filter expects. 0.5 (W3's level) makes the filter so
    # fast that quantisation noise reaches the torque (1.1 N·m rms at rest); 0.02 is smooth
    # (0.2 N·m rms) but too slow to catch the 0.5 N·m pulse before saturation; 0.1 passes both
    process_std: float = 0.1
    theta1_resolution: float = 0.000125  # rad (W7), sets the measurement noise
    theta2_resolution: float = 0.000025
    sensor_noise_std: float = 0.0  # rad, extra white noise on both encoders
    model: str = "plant"  # "plant": design on the scenario's parameters; "nominal": the paper's
    # "kalman" (the filter above) or "difference": filtered differences of the angles, no
    # model (controllers/lqr_integral.py; robust to the ±5 % box where the filter is not)
    velocity: str = "kalman"
    velocity_cutoff_rad_s: float = 100.0  # "difference": the filter's corner
    integral: bool = False  # integral action on θ1 (needs velocity = "difference")
    q_integral: float = 1e5  # LQR weight on ∫(θ1 − θ1o) dt, (rad·s)⁻²
    integral_error_limit_deg: float = 0.05  # the integrated θ1 error is clipped to ± this


_CHOICES = {"model": ("plant", "nominal"), "velocity": ("kalman", "difference")}


def _config(ctx: ControllerContext, params: dict) -> LqrConfig:
    fields = LqrConfig.__dataclass_fields__
    problems = []
    kw = {}
    for key, value in params.items():
        if key not in fields:
            problems.append(ctx.bad(key, f"one of {sorted(fields)}", key))
            continue
        default = fields[key].default
        if isinstance(default, tuple):
            ok = (isinstance(value, list) and len(value) == 4 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and v >= 0 for v in value))
            if not ok:
                problems.append(ctx.bad(key, "a list of 4 numbers >= 0", value))
                continue
            value = tuple(float(v) for v in value)
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                problems.append(ctx.bad(key, "true or false", value))
                continue
        elif isinstance(default, str):
            if value not in _CHOICES[key]:
                problems.append(ctx.bad(key, " or ".join(map(repr, _CHOICES[key])), value))
                continue
        elif isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0 or (
                key in _POSITIVE and value <= 0):
            problems.append(ctx.bad(key, "a number > 0" if key in _POSITIVE
                                    else "a number >= 0", value))
            continue
        kw[key] = value
    if kw.get("integral") and kw.get("velocity", "kalman") != "difference":
        problems.append(ctx.bad("integral", "integral = true with velocity = 'difference' "
                                "(the Kalman filter has no integral state)", True))
    if problems:
        raise InputError(problems)
    return LqrConfig(**kw)


_POSITIVE = ("r", "torque_limit", "velocity_cutoff_rad_s", "integral_error_limit_deg")


@dataclass(frozen=True)
class LqrDesign:
    theta_o: np.ndarray  # (θ1o, θ2o), rad
    teq: float
    K: np.ndarray  # 1×4
    M: np.ndarray  # 4×2 current-estimator gain
    Ad: np.ndarray
    Bd: np.ndarray
    closed_loop_poles: np.ndarray
    estimator_poles: np.ndarray
    Ts: float  # s, the period it was discretised at


def design(theta1o: float, Ts: float, cfg: LqrConfig, params: dict | None = None) -> LqrDesign:
    import control  # here, not at import: `testbench validate` checks without designing

    leg = linear_leg(theta1o, params if cfg.model == "plant" else None)
    th2o, teq = leg.theta2o, leg.teq
    Ad, Bd = leg.zoh(Ts)
    _, Ed = leg.zoh_disturbance(Ts)
    K, _, cl = control.dlqr(Ad, Bd, np.diag(cfg.q), np.array([[cfg.r]]))
    rn = np.diag([cfg.theta1_resolution**2 / 12 + cfg.sensor_noise_std**2,
                  cfg.theta2_resolution**2 / 12 + cfg.sensor_noise_std**2])
    rn += 1e-14 * np.eye(2)  # keep RN positive definite with ideal sensors
    qn = cfg.process_std**2 * np.eye(2)
    _, P, est = control.dlqe(Ad, Ed, C_MEAS, qn, rn)
    M = P @ C_MEAS.T @ np.linalg.inv(C_MEAS @ P @ C_MEAS.T + rn)
    return LqrDesign(np.array([theta1o, th2o]), teq, np.asarray(K), M, Ad, Bd,
                     np.asarray(cl), np.asarray(est), Ts)


class LqrController:
    """Component: inputs theta1, theta2 (measured, rad); output tau (N·m, saturated)."""

    inputs = ("theta1", "theta2")
    outputs = ("tau",)

    def __init__(self, name: str, d: LqrDesign, torque_limit: float):
        self.name = name
        self.design = d
        self.limit = float(torque_limit)
        # one step in two products over w = [x̄; y − θo]: x̂ = [F, M] w with F = I − M C,
        # v = −K x̂ = Kw·w and x̄⁺ = Ad x̂ + Bd (τ − Teq) = Hw·w + Bd (τ − Teq)
        FM = np.hstack([np.eye(4) - d.M @ C_MEAS, d.M])
        self._Kw = (-d.K[0]) @ FM
        self._Hw = d.Ad @ FM
        self._bd = d.Bd[:, 0].copy()
        self._w = np.zeros(6)
        self._out = np.zeros(1)

    def linear(self):
        """The unsaturated controller, y → u at its period (``controllers/linear_loop.py``):
        state x̄, u = −K x̂, x̂ = (I − M C) x̄ + M y, x̄⁺ = (Ad − Bd K) x̂."""
        d = self.design
        F = np.eye(4) - d.M @ C_MEAS
        closed = d.Ad - d.Bd @ d.K
        return closed @ F, closed @ d.M, -d.K @ F, -d.K @ d.M, d.Ts

    def start(self, t0_ns: int) -> np.ndarray:
        self._started = False
        self._out[0] = self.design.teq
        return self._out.copy()

    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        d, w = self.design, self._w
        np.subtract(u, d.theta_o, out=w[4:])
        if not self._started:  # start the filter at the first measurement, at rest:
            w[:4] = 0.0  # from x̄ = 0 a released leg would see a step error
            w[:2] = w[4:]
            self._started = True
        tau = d.teq + float(self._Kw @ w)
        if not math.isfinite(tau):
            raise ComponentError(self.name, f"non-finite torque command at t = {t_ns * 1e-9:.6f} s")
        if tau > self.limit:
            tau = self.limit
        elif tau < -self.limit:
            tau = -self.limit
        xbar = self._Hw @ w
        xbar += self._bd * (tau - d.teq)
        w[:4] = xbar
        self._out[0] = tau
        return self._out

    non_finite_message = "non-finite torque command at t = {t:.6f} s"

    def native(self) -> StateSpace | None:
        """This step as a compiled block (testbench/native_blocks.py): z = w, the filter
        started at x̄ = (y − θo, 0, 0), τ = sat(Teq + Kw·w), x̄⁺ = Hw·w + Bd (τ − Teq)."""
        d = self.design
        spec = StateSpace(self._Hw, self._Kw, self._bd, d.theta_o, d.teq, -self.limit,
                          self.limit, correction="applied", init="copy")
        return spec if contiguous(*spec.arrays()) else None

    def safe_stop(self) -> None:
        self._out[0] = 0.0

    def close(self) -> None:
        pass


# The shortest controller period the LQR is designed at. Its discrete closed-loop and filter
# poles sit at |z| = exp(-s Ts), within ~2e-6 of z = 1 at Ts = 1e-6 s, where python-control's
# Riccati solver (slycot) fails; it succeeds from about 3e-6 s. 1e-5 s keeps a 3x margin.
MIN_PERIOD_S = 1e-5


def check_lqr(ctx: ControllerContext, params: dict) -> LqrConfig:
    """What make_lqr checks before it designs (InputError): ``testbench validate``."""
    cfg = _config(ctx, params)
    need = f"a controller period of at least {MIN_PERIOD_S:g} s for the LQR (its Riccati " \
           "design is ill-conditioned below: the poles crowd z = 1)"
    if ctx.dt_s < MIN_PERIOD_S:
        raise InputError(Problem(ctx.source, "run.step", need, f"{ctx.dt_s:g} s (run.step "
                                 "times the controller.rate_hz divider)"))
    return cfg


def make_lqr(ctx: ControllerContext, params: dict) -> LqrController:
    cfg = check_lqr(ctx, params)
    theta1o = theta1o_of(ctx)
    try:
        if cfg.velocity == "difference":
            from . import lqr_integral as li

            di = li.design(theta1o, ctx.dt_s, cfg.q, cfg.q_integral if cfg.integral
                           else None, cfg.r, cfg.velocity_cutoff_rad_s,
                           dict(ctx.plant_params) if cfg.model == "plant" else {})
            return li.IntegralLqrController(ctx.name, di, cfg.torque_limit,
                                            math.radians(cfg.integral_error_limit_deg))
        d = design(theta1o, ctx.dt_s, cfg, dict(ctx.plant_params))
    except (ArithmeticError, ValueError, np.linalg.LinAlgError) as e:  # slycot, scipy
        msg = " ".join(str(e).split()) or type(e).__name__
        raise InputError(Problem(ctx.source, "run.step", "a controller period the LQR can be "
                                 "designed at", f"{ctx.dt_s:g} s ({type(e).__name__}: "
                                 f"{msg[:200]})")) from None
    return LqrController(ctx.name, d, cfg.torque_limit)


make_lqr.check = check_lqr  # testbench validate: the parameters without the design
