"""The leg's Lagrangian in sympy, and the code generated from it (leg_generated.h,
leg_numeric.py). ``plant_models.leg.derive`` holds the parameters and the numeric side and
imports this module, with sympy, only when one of these names is asked for.

    python -m plant_models.leg.derive      # regenerate leg_generated.h and leg_numeric.py
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import sympy as sp

from .derive import HEADER, PARAM_NAMES, PYMODULE, SIDE, _pvec, equilibrium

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


@functools.lru_cache(maxsize=2)
def lambdified(side: int = SIDE):
    """rhs, jacobians and com_x by sympy.lambdify (the side the generated module is not for)."""
    eqs = derive(side)
    args = (STATE, INPUT, tuple(P[k] for k in PARAM_NAMES))
    f = eqs.rhs()
    rhs = sp.lambdify(args, list(f), "math")
    jac = sp.lambdify(args, (f.jacobian(STATE), f.jacobian(INPUT)), "numpy")
    com = sp.lambdify(args[::2], eqs.com[0], "math")
    return rhs, jac, com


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
