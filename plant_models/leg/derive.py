"""Equations of motion of the underactuated leg, derived from a Lagrangian with sympy.

Geometry (paper Fig. 1, nomenclature): the pivot (ankle) is the origin, x horizontal, y up.
θ1 is link 1 from the horizontal, CCW positive; θ2 is link 2 relative to link 1, CCW positive.
Link 1's centre of mass lies Lc1y along the link and Lc1x perpendicular to it, on the
counter-clockwise side (``SIDE = +1``: offset along (−sin θ1, cos θ1)). That side is forced by
the measured steady state θ1 ≈ 89.78°, θ2 ≈ −3.15° (paper §5): with the other side the upright
equilibrium at θ1o = 90° has θ2o = +3.14°. See README.md, erratum E1.

Kinetic energy: both links, plus the reflected inertia of the transmission n²·Im on the knee
(the rotor spins at n·θ̇2 relative to link 1; like the paper we keep only the n² term).
Generalised forces: τ1 = d1, τ2 = T + d2. A disturbance torque d2 on link 2 reacts equally and
oppositely on link 1, so in relative coordinates it enters exactly like the knee torque T.

Run ``python -m plant_models.leg.derive`` to regenerate ``leg_generated.h``.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import sympy as sp

from plant_models.params import param_vector

HERE = Path(__file__).resolve().parent
HEADER = HERE / "leg_generated.h"
PYMODULE = HERE / "leg_numeric.py"

#: parameter order shared with the generated C (p[i]) and the FMU
PARAM_NAMES = ("L1", "Lc1x", "Lc1y", "Lc2", "M1", "M2", "I1", "I2", "Im", "n", "g")
#: the paper's values, §5 (g is standard gravity)
PARAMS: dict[str, float] = {
    "L1": 0.508, "Lc1x": 0.008, "Lc1y": 0.298, "Lc2": 0.304, "M1": 17.007, "M2": 8.174,
    "I1": 0.559, "I2": 0.390, "Im": 0.0020, "n": 60.0, "g": 9.81,
}
PARAM_UNITS = {
    "L1": "m", "Lc1x": "m", "Lc1y": "m", "Lc2": "m", "M1": "kg", "M2": "kg",
    "I1": "kg.m2", "I2": "kg.m2", "Im": "kg.m2", "n": "1", "g": "m/s2",
}
PARAM_DESCRIPTIONS = {
    "L1": "length of link 1", "Lc1x": "link-1 centre of mass, perpendicular offset (CCW side)",
    "Lc1y": "link-1 centre of mass along the link", "Lc2": "link-2 centre of mass along the link",
    "M1": "mass of link 1", "M2": "mass of link 2", "I1": "inertia of link 1 about its centre of mass",
    "I2": "inertia of link 2 about its centre of mass",
    "Im": "inertia of transmission, pulleys and belt (motor side)", "n": "transmission ratio",
    "g": "gravitational acceleration",
}
SIDE = +1  # which side of link 1 Lc1x lies on: +1 CCW (derived), −1 as the paper's G1 prints

t = sp.Symbol("t")
th1, th2, w1, w2 = sp.symbols("theta1 theta2 omega1 omega2")
T, d1, d2 = sp.symbols("tau_knee d1 d2")
P = {k: sp.Symbol(k, positive=True) for k in PARAM_NAMES}
L1, Lc1x, Lc1y, Lc2, M1, M2, I1, I2, Im, n, g = (P[k] for k in PARAM_NAMES)
STATE = (th1, th2, w1, w2)
INPUT = (T, d1, d2)


class LegEquations:
    """H(θ) θ̈ + C(θ, θ̇) θ̇ + G(θ) = τ, derived from positions and energies."""

    def __init__(self, side: int = SIDE):
        q1, q2 = sp.Function("q1")(t), sp.Function("q2")(t)
        e1 = sp.Matrix([sp.cos(q1), sp.sin(q1)])
        n1 = sp.Matrix([-sp.sin(q1), sp.cos(q1)])  # CCW perpendicular of link 1
        e2 = sp.Matrix([sp.cos(q1 + q2), sp.sin(q1 + q2)])
        r1 = Lc1y * e1 + side * Lc1x * n1
        r2 = L1 * e1 + Lc2 * e2
        v1, v2 = r1.diff(t), r2.diff(t)
        qd1, qd2 = q1.diff(t), q2.diff(t)
        kinetic = (M1 * v1.dot(v1) + I1 * qd1**2 + M2 * v2.dot(v2)
                   + I2 * (qd1 + qd2) ** 2 + n**2 * Im * qd2**2) / 2
        potential = g * (M1 * r1[1] + M2 * r2[1])
        lag = kinetic - potential
        subs = {qd1.diff(t): sp.Symbol("a1"), qd2.diff(t): sp.Symbol("a2")}
        subs2 = {qd1: w1, qd2: w2}
        subs3 = {q1: th1, q2: th2}

        def plain(e):
            return sp.simplify(e.subs(subs).subs(subs2).subs(subs3))

        eqs = [plain(lag.diff(qd).diff(t) - lag.diff(q)) for q, qd in ((q1, qd1), (q2, qd2))]
        a = sp.Matrix([sp.Symbol("a1"), sp.Symbol("a2")])
        eq = sp.Matrix(eqs)
        self.H = sp.simplify(eq.jacobian(a))
        rest = sp.simplify(eq - self.H * a)  # C θ̇ + G
        self.G = sp.simplify(rest.subs({w1: 0, w2: 0}))
        self.c_vec = sp.simplify(rest - self.G)  # C(θ, θ̇) θ̇
        self.C = self._christoffel_C()
        self.tau = sp.Matrix([d1, T + d2])
        self.com = (M1 * r1.subs(subs3) + M2 * r2.subs(subs3)) / (M1 + M2)
        self.kinetic = sp.simplify(kinetic.subs(subs2).subs(subs3))
        self.potential = sp.simplify(potential.subs(subs3))

    def _christoffel_C(self) -> sp.Matrix:
        """C from Christoffel symbols of the first kind (so Ḣ − 2C is skew-symmetric)."""
        q, qd = (th1, th2), (w1, w2)
        C = sp.zeros(2, 2)
        for k in range(2):
            for j in range(2):
                C[k, j] = sp.simplify(sum(
                    (self.H[k, j].diff(q[i]) + self.H[k, i].diff(q[j]) - self.H[i, j].diff(q[k]))
                    * qd[i] / 2 for i in range(2)))
        return C

    @functools.cached_property
    def accel(self) -> sp.Matrix:
        """θ̈ = H⁻¹ (τ − C θ̇ − G), with the 2×2 inverse written out."""
        H = self.H
        det = H[0, 0] * H[1, 1] - H[0, 1] ** 2
        Hinv = sp.Matrix([[H[1, 1], -H[0, 1]], [-H[0, 1], H[0, 0]]]) / det
        return Hinv * (self.tau - self.c_vec - self.G)

    def rhs(self) -> sp.Matrix:
        return sp.Matrix([w1, w2, *self.accel])


@functools.lru_cache(maxsize=2)
def derive(side: int = SIDE) -> LegEquations:
    return LegEquations(side)


def _pvec(params: dict | None) -> list[float]:
    return param_vector(PARAMS, PARAM_NAMES, params, "leg")


@functools.lru_cache(maxsize=2)
def _lambdified(side: int = SIDE):
    """Numeric functions (rhs, jacobians, com_x). For the derived side they come from the
    generated module leg_numeric.py (no sympy at run time); for the other side, lambdify."""
    if side == SIDE:
        from . import leg_numeric as gen

        return gen.rhs, gen.jacobians, gen.com_x
    eqs = derive(side)
    args = (STATE, INPUT, tuple(P[k] for k in PARAM_NAMES))
    f = eqs.rhs()
    rhs = sp.lambdify(args, list(f), "math")
    jac = sp.lambdify(args, (f.jacobian(STATE), f.jacobian(INPUT)), "numpy")
    com = sp.lambdify(args[::2], eqs.com[0], "math")
    return rhs, jac, com


def numeric_rhs(params: dict | None = None, side: int = SIDE):
    """f(t, x, u) -> ẋ as a numpy array; x = [θ1, θ2, ω1, ω2], u = [T, d1, d2] (default 0)."""
    f = _lambdified(side)[0]
    p = _pvec(params)

    def rhs(_t, x, u=(0.0, 0.0, 0.0)):
        return np.array(f(tuple(x), tuple(u), p))

    return rhs


def com_x(x, params: dict | None = None, side: int = SIDE) -> float:
    """Horizontal position of the centre of mass relative to the pivot (m)."""
    return float(_lambdified(side)[2](tuple(x), _pvec(params)))


def equilibrium(theta1o: float, params: dict | None = None, side: int = SIDE):
    """The equilibrium family, eqs. (2)–(3) corrected: (θ2o, Teq) for a given θ1o (rad).

    G1 = 0 puts the centre of mass over the pivot:
    cos(θ1o+θ2o) = −[(M1 Lc1y + M2 L1) cos θ1o − side·M1 Lc1x sin θ1o] / (M2 Lc2),
    choosing θ1o+θ2o in (0, π) (link 2 above the knee). Teq = G2 = M2 g Lc2 cos(θ1o+θ2o).
    """
    p = dict(zip(PARAM_NAMES, _pvec(params)))
    c = -((p["M1"] * p["Lc1y"] + p["M2"] * p["L1"]) * math.cos(theta1o)
          - side * p["M1"] * p["Lc1x"] * math.sin(theta1o)) / (p["M2"] * p["Lc2"])
    if abs(c) > 1:
        raise ValueError(f"no equilibrium with theta1o = {math.degrees(theta1o):.3f} deg: "
                         f"the centre of mass cannot be brought over the pivot")
    phi = math.acos(c)
    return phi - theta1o, p["M2"] * p["g"] * p["Lc2"] * c


def linearize(theta1o: float, params: dict | None = None, side: int = SIDE):
    """A (4×4), B (4×1 for T), E (4×2 for d1, d2) of ẋ = f(x, u) at (θ1o, θ2o, Teq),
    from the symbolic Jacobians (generated code) evaluated at the equilibrium. States are
    deviations x − xo."""
    th2o, teq = equilibrium(theta1o, params, side)
    Jx, Ju = _lambdified(side)[1]((theta1o, th2o, 0.0, 0.0), (teq, 0.0, 0.0), _pvec(params))
    Jx, Ju = np.array(Jx, dtype=float), np.array(Ju, dtype=float)
    return Jx, Ju[:, :1], Ju[:, 1:]


def linearize_symbolic(theta1o: float, params: dict | None = None, side: int = SIDE):
    """The same as :func:`linearize` by sympy substitution (slow; the check of the generated code)."""
    eqs = derive(side)
    th2o, teq = equilibrium(theta1o, params, side)
    pv = dict(zip((P[k] for k in PARAM_NAMES), _pvec(params)))
    point = {th1: theta1o, th2: th2o, w1: 0, w2: 0, T: teq, d1: 0, d2: 0, **pv}
    f = eqs.rhs()
    A = np.array(f.jacobian(STATE).subs(point).evalf(), dtype=float)
    B = np.array(f.jacobian([T]).subs(point).evalf(), dtype=float)
    E = np.array(f.jacobian([d1, d2]).subs(point).evalf(), dtype=float)
    return A, B, E


def python_source() -> str:
    """Python for rhs, jacobians and com_x (sympy cse + pycode), like the C header."""
    eqs = derive()
    f = eqs.rhs()
    names = {**{P[k]: sp.Symbol(f"p[{i}]") for i, k in enumerate(PARAM_NAMES)},
             **{s_: sp.Symbol(f"x[{i}]") for i, s_ in enumerate(STATE)},
             **{s_: sp.Symbol(f"u[{i}]") for i, s_ in enumerate(INPUT)}}

    def fn(header, exprs, ret):
        reps, red = sp.cse([e.subs(names) for e in exprs], symbols=sp.numbered_symbols("c"))
        body = [f"    {s_} = {sp.pycode(e, fully_qualified_modules=True)}" for s_, e in reps]
        body += [f"    r{i} = {sp.pycode(e, fully_qualified_modules=True)}" for i, e in enumerate(red)]
        return "\n".join([header, *body, f"    return {ret(len(red))}", "", ""])

    rhs = fn("def rhs(x, u, p):", list(f), lambda n: "[" + ", ".join(f"r{i}" for i in range(n)) + "]")
    jx, ju = f.jacobian(STATE), f.jacobian(INPUT)

    def mats(n):
        rows = lambda off, cols: "[" + ", ".join(  # noqa: E731
            "[" + ", ".join(f"r{off + r * cols + c}" for c in range(cols)) + "]" for r in range(4)) + "]"
        return f"{rows(0, 4)}, {rows(16, 3)}"

    jac = fn("def jacobians(x, u, p):", list(jx) + list(ju), mats)
    com = fn("def com_x(x, p):", [eqs.com[0]], lambda n: "r0")
    return (f'''"""GENERATED by plant_models/leg/derive.py from the sympy Lagrangian -- do not edit.

p = [{", ".join(PARAM_NAMES)}]; x = [theta1, theta2, omega1, omega2]; u = [tau_knee, d1, d2].
rhs -> dx/dt; jacobians -> (d rhs/dx 4x4, d rhs/du 4x3); com_x -> m.
"""

import math

''' + "\n" + rhs + jac + com).rstrip() + "\n"


def write_py(path: Path = PYMODULE) -> Path:
    path.write_text(python_source())
    return path


def write_c(path: Path = HEADER) -> Path:
    """Generate C for the derivative function and com_x (sympy cse + ccode)."""
    eqs = derive()
    psyms = {P[k]: sp.Symbol(f"p[{i}]") for i, k in enumerate(PARAM_NAMES)}
    xsyms = {s: sp.Symbol(f"x[{i}]") for i, s in enumerate(STATE)}
    usyms = {s: sp.Symbol(f"u[{i}]") for i, s in enumerate(INPUT)}
    allsubs = {**psyms, **xsyms, **usyms}
    acc = [e.subs(allsubs) for e in eqs.accel]
    com = eqs.com[0].subs(allsubs)

    def body(exprs, targets):
        reps, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("c"))
        lines = [f"    const double {s} = {sp.ccode(e)};" for s, e in reps]
        lines += [f"    {tgt} = {sp.ccode(e)};" for tgt, e in zip(targets, reduced)]
        return "\n".join(lines)

    text = f"""/* GENERATED by plant_models/leg/derive.py from the sympy Lagrangian -- do not edit.
 * p = [{", ".join(PARAM_NAMES)}]
 * x = [theta1, theta2, omega1, omega2] (rad, rad/s); u = [tau_knee, d1, d2] (N.m)
 */
#ifndef LEG_GENERATED_H
#define LEG_GENERATED_H
#include <math.h>

#define LEG_N_PARAMS {len(PARAM_NAMES)}

static void leg_derivatives(const double *p, const double *x, const double *u, double *dx) {{
    dx[0] = x[2];
    dx[1] = x[3];
{body(acc, ["dx[2]", "dx[3]"])}
}}

static double leg_com_x(const double *p, const double *x) {{
    double out;
{body([com], ["out"])}
    return out;
}}

#endif
"""
    path.write_text(text)
    return path


if __name__ == "__main__":
    print(f"wrote {write_c()}")
    print(f"wrote {write_py()}")
