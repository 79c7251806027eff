"""The μ-synthesis controller on the leg: loads a state-space file written by ``testbench synth``.

File (JSON, ``format = "leg-mu-controller"``, ``version = 1``): the continuous controller
ẋk = A xk + B y, u = C xk + D y with y = θ − θo (rad, the two encoder angles minus the
equilibrium) and u = τ − Teq (N·m), plus the equilibrium, the weights and the μ it was
designed for (see ``controllers/mu_synthesis.py``), and ``plant``: the leg's physical
parameters it was designed on (``synth --set plant.M1=…`` for a changed leg; a file without the
table was designed on the paper's leg). Positive feedback: τ = Teq + u.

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

Integral action (files with an ``integral`` table, ``synth leg-mu --robust``): K has a third
input, x_I = ∫(θ1 − θ1o) dt, which the controller integrates itself, appended to its state
and held while the command is clipped (conditional integration; ``controllers/mu_integral.py``:
the augmented discrete controller, why not back-calculation, bumpless start). Such a
controller runs on the Python step (``native`` is None: the hold is a branch). The release start below then
chooses x_I(0) with xk(0).

Release start (``release_gain``): the leg is released at rest, so at the first step the state
is set to xk0 = M y0, M computed once from the linearised leg of the design's equilibrium
(``linear_loop.leg_zoh`` of the file's ``plant`` table, the leg ``synth`` designed on; the
paper's leg for files without one) discretised by
ZOH at the controller period. xk0 minimises the predicted cost of the linear loop released from
rest at the measured angles,

    J = Σₖ (|yₖ|² + r uₖ²) Ts,   r = START_TORQUE_WEIGHT = 1e-3 rad²/(N·m)²,

subject to u₀ = 0 (the first command is Teq: no bump). J is a quadratic form of the loop's
initial state, [xp0; xk0]ᵀ P [xp0; xk0] with P from a discrete Lyapunov equation, so M is one
KKT solve. Why: the controller state has no physical meaning and any xk0 with u₀ = 0 is
"bumpless", but they differ in how much they excite the loop's slow modes. The design keeps a
−0.071 rad/s loop pole (the text's 0.1 rad/s disturbance corner; controllers/README.md), and the
start used before (u₀ = 0 and, weakly, xk at rest for y0) put 1.21° of θ2 into it and
2.63° into each of the −0.233 ± 0.161j pair (modal residues of the linear loop) from the
(1°, −4.7°) release of ``leg_mu_settle``: 0.56° still there at 15 s on the FMU. The least-cost
start puts 0.021° and 0.21° there (linear loop: 0.004° at 15 s). r sets the torque the start
may spend: 1 N·m costs as much as 1.8° of error. From (1°, −4.7°) the linear loop's peak is
3.0 N·m (the old start: 3.6 N·m); r ≈ 1.4e-5, the ratio of the design's own DC weights
(W1(0)/W6(θ2, 0))², would ask 24 N·m and saturate. With a zero state instead, the
feed-through alone answers a 1° θ1 offset with D y0 ≈ 115 N·m (D = [6604, −8656] N·m/rad) and
throws the leg over. The start assumes rest (unmeasured velocities zero), as the LQR's Kalman
filter does at its first measurement.
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from plant_models.leg import derive
from testbench.errors import ComponentError, InputError, Problem
from testbench.native_blocks import StateSpace, contiguous

from .linear_loop import CP, leg_zoh, loop_matrix
from .registry import ControllerContext, theta1o_of

if TYPE_CHECKING:
    import control

FORMAT = "leg-mu-controller"
VERSION = 1
ANTIWINDUP = ("none", "observer")  # module docstring: what each does under saturation
START_TORQUE_WEIGHT = 1e-3  # release start: weight r of u² against |y|² (docstring)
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
    plant: dict  # the leg it was designed on: physical parameters ({}: the paper's, derive.PARAMS)
    #: integral action (files of ``synth leg-mu --robust``): B, D have a third column, the
    #: input ∫(θ1 − θ1o) dt, held while clipped ({"antiwindup": "conditional"}; docstring)
    integral: dict | None = None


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
    integral = doc.get("integral")
    if integral is not None and not (isinstance(integral, dict)
                                     and integral.get("antiwindup") == "conditional"):
        problems.append(Problem(src, "integral", 'a table with antiwindup = "conditional"',
                                repr(integral)[:60]))
        integral = None
    n_in = 3 if integral is not None else 2
    B = _matrix(ss, "B", (n, n_in), src, problems)
    C = _matrix(ss, "C", (1, n), src, problems)
    D = _matrix(ss, "D", (1, n_in), src, problems)
    vals = {}
    for k in ("theta1o", "theta2o", "teq"):
        v = eq.get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            problems.append(Problem(src, f"equilibrium.{k}", "a finite number", repr(v)))
        else:
            vals[k] = float(v)
    plant = doc.get("plant", {})  # files written before synth recorded it: the paper's leg
    if not isinstance(plant, dict):
        problems.append(Problem(src, "plant", "a table of the leg's physical parameters",
                                repr(plant)[:60]))
        plant = {}
    for k, v in plant.items():
        if k not in derive.PARAMS:
            problems.append(Problem(src, f"plant.{k}", "one of " + ", ".join(derive.PARAM_NAMES),
                                    repr(k)))
        elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            problems.append(Problem(src, f"plant.{k}", "a finite number", repr(v)))
    if problems:
        raise InputError(problems)
    return MuFile(A, B, C, D, vals["theta1o"], vals["theta2o"], vals["teq"],
                  {k: v for k, v in doc.items() if k not in ("controller",)},
                  {k: float(v) for k, v in plant.items()}, integral)


def tustin(A, B, C, D, Ts: float):
    import control  # here, not at import: `testbench validate` checks without building

    sysd = control.c2d(control.ss(A, B, C, D), Ts, method="tustin")
    return (np.asarray(sysd.A), np.asarray(sysd.B), np.asarray(sysd.C), np.asarray(sysd.D))


def antiwindup_gain(Ad: np.ndarray, Cd: np.ndarray) -> np.ndarray:
    """Steady-state Kalman gain of (Ad, Cd); zeros if the Riccati solver fails (then the
    controller runs with plain clipping, which is safe only because the designed K is stable)."""
    import control

    n = Ad.shape[0]
    try:
        L, _, _ = control.dlqe(Ad, np.eye(n), Cd, np.eye(n), np.eye(Cd.shape[0]))
    except Exception:  # noqa: BLE001  (slycot: ill-conditioned Riccati equation)
        return np.zeros((n, Cd.shape[0]))
    return np.asarray(L)  # current-estimator gain; use Ad·L for the one-step form


def release_gain(Ad, Bd, Cd, Dd, Ap, Bp, Ts: float,
                 r: float = START_TORQUE_WEIGHT) -> np.ndarray | None:
    """M (n×2) with xk0 = M y0: the controller state of least J for a release at rest from
    y0 (module docstring). (Ap, Bp): the leg's 4-state model, ZOH at Ts, y = its angles.
    None if this controller does not stabilise that model (J is then infinite)."""
    import scipy.linalg

    n = Ad.shape[0]
    Acl = loop_matrix(Ad, Bd, Cd, Dd, Ap, Bp)
    if not np.all(np.abs(np.linalg.eigvals(Acl)) < 1.0):
        return None
    Cy = np.hstack([CP, np.zeros((2, n))])
    Cu = np.hstack([Dd @ CP, Cd])
    P = scipy.linalg.solve_discrete_lyapunov(Acl.T, (Cy.T @ Cy + r * Cu.T @ Cu) * Ts)
    # min [E y0; x]' P [E y0; x] s.t. Cd x + Dd y0 = 0, E = [I; 0]: KKT, linear in y0
    kkt = np.block([[2 * P[4:, 4:], Cd.T], [Cd, np.zeros((1, 1))]])
    rhs = np.vstack([-2 * P[4:, :2], -Dd])
    return np.linalg.lstsq(kkt, rhs, rcond=None)[0][:n]


class MuController:
    """Component: inputs theta1, theta2 (measured, rad); output tau (N·m, saturated)."""

    inputs = ("theta1", "theta2")
    outputs = ("tau",)

    def __init__(self, name: str, f: MuFile, Ts: float, torque_limit: float = 13.3,
                 antiwindup: str = "none"):
        self.name = name
        self.file = f
        self.limit = float(torque_limit)
        self.Ts = float(Ts)
        self.Ad, self.Bd, self.Cd, self.Dd = tustin(f.A, f.B, f.C, f.D, Ts)
        n = f.A.shape[0]
        self.L = (self.Ad @ antiwindup_gain(self.Ad, self.Cd)[:, :1]
                  if antiwindup == "observer" and n else np.zeros((n, 1)))
        if f.integral is not None:
            from .mu_integral import augment

            self.Ad, self.Bd, self.Cd, self.Dd, self.L = augment(
                self.Ad, self.Bd, self.Cd, self.Dd, self.L, Ts)
            n += 1
        self._freeze = n - 1 if f.integral is not None else None  # x_I: held while clipped
        self._c = self.Cd[0].copy()
        self._d = self.Dd[0].copy()
        self._l = self.L[:, 0].copy()
        self._theta_o = np.array([f.theta1o, f.theta2o])
        self.M = release_gain(self.Ad, self.Bd, self.Cd, self.Dd,
                              *leg_zoh(f.theta1o, Ts, f.plant), Ts)
        self._x = np.zeros(n)
        self._started = False
        self._y = np.zeros(2)
        self._out = np.zeros(1)

    def fresh(self) -> "MuController":
        """A controller sharing this one's (read-only) matrices with its own state."""
        c = copy.copy(self)
        c._x, c._y, c._out = np.zeros_like(self._x), np.zeros(2), np.zeros(1)
        c._started = False
        return c

    def linear(self):
        """The unsaturated controller, y → u at its period (``controllers/linear_loop.py``)."""
        return self.Ad, self.Bd, self.Cd, self.Dd, self.Ts

    def start(self, t0_ns: int) -> np.ndarray:
        self._x[:] = 0.0
        self._started = False
        self._out[0] = self.file.teq
        return self._out.copy()

    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        y = np.subtract(u, self._theta_o, out=self._y)
        if not self._started:
            self._started = True
            if np.all(np.isfinite(y)) and self.M is not None:
                self._x = self.M @ y
        v = float(self._c @ self._x + self._d @ y)
        tau = self.file.teq + v
        if not math.isfinite(tau):
            raise ComponentError(self.name, f"non-finite torque command at t = {t_ns * 1e-9:.6f} s")
        sat = min(max(tau, -self.limit), self.limit)
        x = self.Ad @ self._x + self.Bd @ y
        if sat != tau:
            x += self._l * (sat - tau)
            if self._freeze is not None:  # conditional integration (mu_integral.py)
                x[self._freeze] = self._x[self._freeze]
        self._x = x
        self._out[0] = sat
        return self._out

    non_finite_message = "non-finite torque command at t = {t:.6f} s"

    def native(self) -> StateSpace | None:
        """This step as a compiled block (testbench/native_blocks.py): τ = sat(Teq + c·xk +
        d·y), xk⁺ = Ad xk + Bd y (+ L (sat − τ) when clipped), xk = M y at the first step."""
        if self._freeze is not None:  # the held integrator is a branch the block lacks
            return None
        spec = StateSpace(self.Ad, self._c, self._l, self._theta_o, self.file.teq,
                          -self.limit, self.limit, split=True, B=self.Bd, D=self._d,
                          correction="clipped", init="gain" if self.M is not None else None,
                          M=self.M)
        return spec if contiguous(*spec.arrays()) else None

    def safe_stop(self) -> None:
        self._out[0] = 0.0

    def close(self) -> None:
        pass


def make_mu(ctx: ControllerContext, params: dict, check_only: bool = False) -> MuController:
    """The μ controller; ``check_only``: the parameters and the file, without building it
    (``testbench validate``; whether it stabilises the leg is checked when it is built)."""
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
    theta1o = theta1o_of(ctx)
    path = Path(fname)
    if not path.is_absolute() and not path.exists():
        path = REPO / path
    try:
        st = path.stat()
        key = (str(path.resolve()), st.st_mtime_ns, st.st_size, ctx.name, ctx.dt_s,
               theta1o, float(limit), antiwindup)
    except OSError:
        key = None  # load() reports the file
    proto = _BUILT.get(key) if key is not None else None
    if proto is None:
        f = load(path)
        if abs(f.theta1o - theta1o) > 1e-6:
            raise InputError(Problem(str(path), "equilibrium.theta1o",
                                     f"the scenario's theta1o = {theta1o:.6f} rad",
                                     f"{f.theta1o:.6f} rad (redesign with synth --theta1-deg)"))
        if check_only:
            return None
        proto = MuController(ctx.name, f, ctx.dt_s, float(limit), antiwindup)
        if proto.M is None:
            raise InputError(Problem(str(path), "controller", "a controller that stabilises "
                                     "the leg linearised at its equilibrium", "an unstable loop"))
        if key is not None:
            _BUILT[key] = proto
    return None if check_only else proto.fresh()


#: built controllers by (file, mtime, size, name, period, theta1o, limit, antiwindup): the
#: discretisation and release gain are pure functions of these, and a sweep (montecarlo,
#: leg_survival) builds the same controller once per run
_BUILT: dict[tuple, MuController] = {}


def write(path: str | Path, K: control.StateSpace, equilibrium: dict, meta: dict) -> Path:
    """Write a controller file (the inverse of :func:`load`); ``meta`` may hold ``integral``
    (then K's third input is ∫(θ1 − θ1o) dt)."""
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


make_mu.check = lambda ctx, params: make_mu(ctx, params, check_only=True)  # testbench validate
