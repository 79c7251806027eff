"""The μ-synthesis controller on the leg: loads a state-space file written by ``testbench synth``.

File (JSON, ``format = "leg-mu-controller"``, ``version = 1``): the continuous controller
ẋk = A xk + B y, u = C xk + D y with y = θ − θo (rad, the two encoder angles minus the
equilibrium) and u = τ − Teq (N·m), plus the equilibrium, the weights and the μ it was
designed for (see ``controllers/mu_synthesis.py``). Positive feedback: τ = Teq + u.

Discretisation: Tustin (bilinear) at the controller period of the scenario, with no
prewarping: it maps the stable continuous controller poles inside the unit circle whatever Ts,
and the loop crossover (a few rad/s) is far below π/Ts (3142 rad/s at 1 kHz).

Saturation and windup: τ is clipped to ±torque_limit (13.3 N·m, W1). What guards the state
(``antiwindup``):

- ``"none"`` (default): the state runs on unchanged. The guard is the design itself: every
  controller mode is stable, and ``synth`` drops the modes slower than 0.02 rad/s
  (``mu_synthesis.drop_slow_modes``), so the slowest one left (committed design: −0.049
  rad/s) has τ ≈ 20 s: the longest saturation in the Fig. 6 scenarios (~0.2 s) moves its state
  by ~1 % of what an integrator would gather, and there is no integrator to wind up.
- ``"observer"``: observer form, xk⁺ = Ad xk + Bd y + L (u_sat − u), L the steady-state Kalman
  gain of (Ad, Cd) (so Ad − L Cd is Schur-stable): the state tracks the torque actually applied.
  Measured worse on the committed design (`leg_mu_disturbance`: the 0.5 N·m recovery 12.8 s
  against 5.6 s with ``"none"``): the correction, u_sat − u of several N·m, is fed into the slow modes, which
  then hold the leg 0.2° off along the equilibrium family for seconds after the pulse.

Unsaturated, both are exactly the designed controller.

Bumpless start: at the first step the state is set to the least-squares solution of
Cd x + Dd y0 = 0 (commanding Teq) and, weighted by 0.01, x = Ad x + Bd y0 (at rest for the first
measurement y0), the way the LQR's Kalman filter starts at the first measurement. The rest
condition is the weaker one because the design has slow modes (committed: a pole at
−0.049 rad/s, 1 − λ(Ad) ≈ 4.9e-5): at full weight a quantisation-sized y0 (half a count) already
sets them to the DC-gain response, a real disturbance of the start. With a zero state the
feed-through alone answers a 1° θ1 start offset with D y0 ≈ 115 N·m (the committed design:
D = [6604, −8656] N·m/rad, so one θ1 count is 0.83 N·m of torque), which
saturates the 13.3 N·m drive for the whole first swing and throws the leg over.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import control
import numpy as np

from testbench.errors import ComponentError, InputError, Problem

from .registry import ControllerContext

FORMAT = "leg-mu-controller"
VERSION = 1
ANTIWINDUP = ("none", "observer")  # module docstring: what each does under saturation
REST_WEIGHT = 0.01  # bumpless start: weight of "at rest" against "commands Teq" (docstring)
DEFAULT_FILE = Path(__file__).resolve().parent / "designs" / "leg_mu.json"
REPO = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class MuFile:
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    theta1o: float
    theta2o: float
    teq: float
    meta: dict


def _matrix(doc: dict, key: str, shape: tuple[int | None, int | None], src: str,
            problems: list) -> np.ndarray | None:
    if key not in doc:
        problems.append(Problem(src, f"controller.{key}", "a matrix of numbers", "missing"))
        return None
    v = doc[key]
    try:
        m = np.array(v, dtype=float)
        if m.size == 0:
            m = m.reshape(shape[0] or 0, shape[1] or 0)
    except (TypeError, ValueError):
        problems.append(Problem(src, f"controller.{key}", "a matrix of numbers", repr(v)[:60]))
        return None
    if m.ndim != 2 or any(s is not None and s != m.shape[i] for i, s in enumerate(shape)):
        want = "×".join("n" if s is None else str(s) for s in shape)
        problems.append(Problem(src, f"controller.{key}", f"a {want} matrix", f"shape {m.shape}"))
        return None
    if not np.all(np.isfinite(m)):
        problems.append(Problem(src, f"controller.{key}", "finite numbers", "NaN or inf"))
        return None
    return m


def load(path: str | Path) -> MuFile:
    """Read and check a controller file; InputError naming the file and field otherwise."""
    src = str(path)
    try:
        doc = json.loads(Path(path).read_text())
    except OSError as e:
        raise InputError(Problem(src, "file", "a readable controller file", e.strerror or str(e)))
    except json.JSONDecodeError as e:
        raise InputError(Problem(src, "file", "JSON", f"line {e.lineno}: {e.msg}"))
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(Problem(src, "format", repr(FORMAT), repr(doc.get("format") if
                                                                     isinstance(doc, dict) else doc)))
    if doc.get("version") != VERSION:
        raise InputError(Problem(src, "version", str(VERSION), repr(doc.get("version"))))
    problems: list = []
    ss, eq = doc.get("controller"), doc.get("equilibrium")
    for name, section in (("controller", ss), ("equilibrium", eq)):
        if not isinstance(section, dict):  # a list or a number here would crash .get below
            problems.append(Problem(src, name, "a table (JSON object)",
                                    "missing" if section is None else repr(section)[:60]))
    if problems:
        raise InputError(problems)
    A = _matrix(ss, "A", (None, None), src, problems)
    n = A.shape[0] if A is not None else None
    if A is not None and A.shape[0] != A.shape[1]:
        problems.append(Problem(src, "controller.A", "a square matrix", f"shape {A.shape}"))
    B = _matrix(ss, "B", (n, 2), src, problems)
    C = _matrix(ss, "C", (1, n), src, problems)
    D = _matrix(ss, "D", (1, 2), src, problems)
    vals = {}
    for k in ("theta1o", "theta2o", "teq"):
        v = eq.get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            problems.append(Problem(src, f"equilibrium.{k}", "a finite number", repr(v)))
        else:
            vals[k] = float(v)
    if problems:
        raise InputError(problems)
    return MuFile(A, B, C, D, vals["theta1o"], vals["theta2o"], vals["teq"],
                  {k: v for k, v in doc.items() if k not in ("controller",)})


def tustin(A, B, C, D, Ts: float):
    sysd = control.c2d(control.ss(A, B, C, D), Ts, method="tustin")
    return (np.asarray(sysd.A), np.asarray(sysd.B), np.asarray(sysd.C), np.asarray(sysd.D))


def antiwindup_gain(Ad: np.ndarray, Cd: np.ndarray) -> np.ndarray:
    """Steady-state Kalman gain of (Ad, Cd); zeros if the Riccati solver fails (then the
    controller runs with plain clipping, which is safe only because the designed K is stable)."""
    n = Ad.shape[0]
    try:
        L, _, _ = control.dlqe(Ad, np.eye(n), Cd, np.eye(n), np.eye(Cd.shape[0]))
    except Exception:  # noqa: BLE001  (slycot: ill-conditioned Riccati equation)
        return np.zeros((n, Cd.shape[0]))
    return np.asarray(L)  # current-estimator gain; use Ad·L for the one-step form


class MuController:
    """Component: inputs theta1, theta2 (measured, rad); output tau (N·m, saturated)."""

    inputs = ("theta1", "theta2")
    outputs = ("tau",)

    def __init__(self, name: str, f: MuFile, Ts: float, torque_limit: float = 13.3,
                 antiwindup: str = "none"):
        self.name = name
        self.file = f
        self.limit = float(torque_limit)
        self.Ad, self.Bd, self.Cd, self.Dd = tustin(f.A, f.B, f.C, f.D, Ts)
        n = f.A.shape[0]
        self.L = (self.Ad @ antiwindup_gain(self.Ad, self.Cd)[:, :1]
                  if antiwindup == "observer" and n else np.zeros((n, 1)))
        self._c = self.Cd[0].copy()
        self._d = self.Dd[0].copy()
        self._l = self.L[:, 0].copy()
        self._theta_o = np.array([f.theta1o, f.theta2o])
        self._x = np.zeros(f.A.shape[0])
        self._started = False
        self._y = np.zeros(2)
        self._out = np.zeros(1)

    def start(self, t0_ns: int) -> np.ndarray:
        self._x[:] = 0.0
        self._started = False
        self._out[0] = self.file.teq
        return self._out.copy()

    def bumpless_state(self, y0: np.ndarray) -> np.ndarray:
        """The state that commands u = 0 for measurement y0, as near rest as it can be."""
        n, w = self.Ad.shape[0], REST_WEIGHT
        M = np.vstack([w * (np.eye(n) - self.Ad), self.Cd])
        r = np.concatenate([w * (self.Bd @ y0), -self.Dd @ y0])
        return np.linalg.lstsq(M, r, rcond=None)[0]

    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        y = np.subtract(u, self._theta_o, out=self._y)
        if not self._started:
            self._started = True
            if np.all(np.isfinite(y)):
                self._x = self.bumpless_state(y)
        v = float(self._c @ self._x + self._d @ y)
        tau = self.file.teq + v
        if not math.isfinite(tau):
            raise ComponentError(self.name, f"non-finite torque command at t = {t_ns * 1e-9:.6f} s")
        sat = min(max(tau, -self.limit), self.limit)
        x = self.Ad @ self._x + self.Bd @ y
        if sat != tau:
            x += self._l * (sat - tau)
        self._x = x
        self._out[0] = sat
        return self._out

    def safe_stop(self) -> None:
        self._out[0] = 0.0

    def close(self) -> None:
        pass


def make_mu(ctx: ControllerContext, params: dict) -> MuController:
    problems = []
    known = {"file", "torque_limit", "antiwindup"}
    for k in params:
        if k not in known:
            problems.append(ctx.bad(k, f"one of {sorted(known)}", k))
    limit = params.get("torque_limit", 13.3)
    if isinstance(limit, bool) or not isinstance(limit, (int, float)) or not limit > 0:
        problems.append(ctx.bad("torque_limit", "a number > 0", limit))
    antiwindup = params.get("antiwindup", "none")
    if antiwindup not in ANTIWINDUP:
        problems.append(ctx.bad("antiwindup", " or ".join(map(repr, ANTIWINDUP)), antiwindup))
    fname = params.get("file", str(DEFAULT_FILE.relative_to(REPO)))
    if not isinstance(fname, str):
        problems.append(ctx.bad("file", "a path string", fname))
    if problems:
        raise InputError(problems)
    path = Path(fname)
    if not path.is_absolute() and not path.exists():
        path = REPO / path
    f = load(path)
    if abs(f.theta1o - ctx.theta1o) > 1e-6:
        raise InputError(Problem(str(path), "equilibrium.theta1o",
                                 f"the scenario's theta1o = {ctx.theta1o:.6f} rad",
                                 f"{f.theta1o:.6f} rad (redesign with synth --theta1-deg)"))
    return MuController(ctx.name, f, ctx.dt_s, float(limit), antiwindup)


def write(path: str | Path, K: control.StateSpace, equilibrium: dict, meta: dict) -> Path:
    """Write a controller file (the inverse of :func:`load`)."""
    doc = {
        "format": FORMAT, "version": VERSION,
        "description": "Leg μ controller (testbench synth leg-mu). Continuous time: "
                       "xk' = A xk + B y, u = C xk + D y, y = [theta1, theta2] - [theta1o, "
                       "theta2o] (rad), tau = teq + u (N.m), positive feedback.",
        "units": {"y": "rad", "u": "N.m", "time": "s"},
        "equilibrium": equilibrium,
        "controller": {k: np.asarray(getattr(K, k), float).tolist() for k in "ABCD"},
        **meta,
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    return path
