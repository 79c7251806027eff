"""Five-DOF biped with a torso (Grizzle, Abba, Plestan 1999): swing phase and impact, with sympy.

Geometry (paper Fig. 1): the stance foot is the origin, x forward (walking left to right), y up.
Every angle is measured **clockwise from the vertical**; θ1 and θ2 are the angles of the
foot -> hip vectors of the stance and swing legs, θ3 that of the hip -> torso vector. All
masses are lumped (no rotational inertia):

    hip        p_H = r (sin θ1, cos θ1)                       mass M_H
    stance leg p_H / 2                                         mass m
    swing leg  p_H − (r/2)(sin θ2, cos θ2)                     mass m
    torso      p_H + l (sin θ3, cos θ3)                        mass M_T
    swing foot p_H − r (sin θ2, cos θ2)                        (on the ground when θ2 = −θ1)

Torques: u1 acts between torso and stance leg, u2 between torso and swing leg. Their
generalised forces come from virtual work on the relative joint angles θ1 − θ3 and θ2 − θ3:
each motor pushes its leg with −u_i and the torso with +u_i, so B = −∂(θ1−θ3, θ2−θ3)/∂θ ᵀ.

Impact (rigid, no rebound, no slip; Hurmuzlu–Marghitu as the paper): in extended
coordinates q_e = (θ, x_f, y_f) (x_f, y_f the stance foot) with inertia D_e, and E the
Jacobian of the swing foot, the impulse F = (F_T, F_N) at the swing foot and the velocities
after it solve  D_e (q̇e⁺ − q̇e⁻) = Eᵀ F,  E q̇e⁺ = 0,  with q̇e⁻ = (ω⁻, 0, 0).
Then the legs swap (eq. 5). ẏ_f⁺ is the vertical velocity of the new swing foot (the old
stance foot) just after the impact: it must be > 0 for the foot to leave the ground (c4).

Run ``python -m plant_models.biped.derive`` to regenerate ``biped_generated.h`` and
``biped_numeric.py``.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import sympy as sp

from plant_models.params import param_vector

HERE = Path(__file__).resolve().parent
HEADER = HERE / "biped_generated.h"
PYMODULE = HERE / "biped_numeric.py"

#: parameter order shared with the generated C (p[i]) and Python
PARAM_NAMES = ("m", "MH", "MT", "r", "l", "g")
#: section V of the paper (g: standard gravity as in the leg model)
PARAMS: dict[str, float] = {"m": 5.0, "MH": 15.0, "MT": 10.0, "r": 1.0, "l": 0.5, "g": 9.81}
PARAM_UNITS = {"m": "kg", "MH": "kg", "MT": "kg", "r": "m", "l": "m", "g": "m/s2"}
PARAM_DESCRIPTIONS = {
    "m": "mass of each leg, lumped at r/2", "MH": "hip mass", "MT": "torso mass, lumped at l",
    "r": "leg length", "l": "hip to torso centre of mass", "g": "gravitational acceleration",
}
#: output coefficients of eqs. (23)-(24): a1_0..a1_3, a2_0..a2_3
A_NAMES = tuple(f"a{i}_{k}" for i in (1, 2) for k in range(4))

P = {k: sp.Symbol(k, positive=True) for k in PARAM_NAMES}
m, MH, MT, r, l, g = (P[k] for k in PARAM_NAMES)
th = sp.Matrix(sp.symbols("theta1:4", real=True))
w = sp.Matrix(sp.symbols("omega1:4", real=True))
u = sp.Matrix(sp.symbols("u1:3", real=True))
xf, yf, vxf, vyf = sp.symbols("x_f y_f vx_f vy_f", real=True)
A_SYMS = sp.Matrix(sp.symbols(" ".join(A_NAMES), real=True))
th1d = sp.Symbol("theta1d", positive=True)


def _up(a):
    return sp.Matrix([sp.sin(a), sp.cos(a)])


class BipedEquations:
    """D(θ) θ̈ + C(θ, ω) ω + G(θ) = B u, and the impact-model matrices D_e, E."""

    def __init__(self):
        t1, t2, t3 = th
        foot = sp.Matrix([xf, yf])
        hip = foot + r * _up(t1)
        self.points = {
            "stance": (m, foot + r / 2 * _up(t1)),
            "hip": (MH, hip),
            "swing": (m, hip - r / 2 * _up(t2)),
            "torso": (MT, hip + l * _up(t3)),
        }
        self.swing_foot = hip - r * _up(t2)
        qe = sp.Matrix([*th, xf, yf])
        # extended inertia: sum of m_i J_iᵀ J_i over the point masses
        De = sp.zeros(5, 5)
        for mass, p in self.points.values():
            J = p.jacobian(qe)
            De += mass * J.T * J
        self.De = De.applyfunc(sp.simplify)
        self.E = self.swing_foot.jacobian(qe)  # 2×5
        at_origin = {xf: 0, yf: 0}
        self.D = self.De[:3, :3]
        self.V = sum(mass * g * p[1] for mass, p in self.points.values()).subs(at_origin)
        self.T = sp.expand((w.T * self.D * w)[0] / 2)
        self.L = self.T - self.V
        self.G = sp.Matrix([sp.diff(self.V, q) for q in th])
        self.C = self._christoffel()
        self.c_vec = (self.C * w).applyfunc(sp.expand)
        rel = sp.Matrix([th[0] - th[2], th[1] - th[2]])
        self.B = -rel.jacobian(th).T
        self.swing_foot_origin = self.swing_foot.subs(at_origin)

    def _christoffel(self) -> sp.Matrix:
        D = self.D
        C = sp.zeros(3, 3)
        for k in range(3):
            for j in range(3):
                C[k, j] = sp.simplify(sum(
                    (D[k, j].diff(th[i]) + D[k, i].diff(th[j]) - D[i, j].diff(th[k])) * w[i] / 2
                    for i in range(3)))
        return C

    def lagrange_residual(self) -> sp.Matrix:
        """d/dt ∂L/∂ω − ∂L/∂θ − B u, with θ̈ as symbols a1..a3: zero on solutions."""
        a = sp.Matrix(sp.symbols("a1:4"))
        dLdw = sp.Matrix([sp.diff(self.L, wi) for wi in w])
        ddt = dLdw.jacobian(th) * w + dLdw.jacobian(w) * a
        return ddt - sp.Matrix([sp.diff(self.L, q) for q in th]) - self.B * u, a

    def bias(self) -> sp.Matrix:
        """B u − C ω − G: the right-hand side of D θ̈ = bias."""
        return self.B * u - self.c_vec - self.G

    @functools.cached_property
    def d_inverse(self) -> sp.Matrix:
        """D⁻¹ as adjugate / determinant (left unsimplified: cse shares the work)."""
        D = self.D
        return D.adjugate() / D.det(method="berkowitz")

    def outputs(self) -> tuple[sp.Matrix, sp.Matrix, sp.Matrix, sp.Matrix]:
        """h, L_f h, L_g L_f h, L_f² h for the polynomial outputs of eqs. (23)-(24).

        h1 = θ3 − η1(θ1), η1 = Σ a1_k θ1^k; h2 = θ2 − η2(θ1),
        η2 = −θ1 + (Σ a2_k θ1^k)(θ1 + θ1d)(θ1 − θ1d). Eq. (6) is a1 = (θ3d, 0, 0, 0), a2 = 0.
        Since h depends on θ only: ẏ = J ω, ÿ = J D⁻¹(bias) + ωᵀ ∇²h ω.
        """
        t1 = th[0]
        eta1 = sum(A_SYMS[k] * t1**k for k in range(4))
        eta2 = -t1 + sum(A_SYMS[4 + k] * t1**k for k in range(4)) * (t1 + th1d) * (t1 - th1d)
        h = sp.Matrix([th[2] - eta1, th[1] - eta2])
        J = h.jacobian(th)
        Lfh = J * w
        hess = sp.Matrix([(w.T * sp.hessian(h[i], th) * w)[0] for i in range(2)])
        Minv = self.d_inverse
        drift = sp.Matrix(self.bias().subs({u[0]: 0, u[1]: 0}))
        LgLfh = J * Minv * self.B
        Lf2h = J * Minv * drift + hess
        return h, Lfh, LgLfh, Lf2h


@functools.lru_cache(maxsize=1)
def derive() -> BipedEquations:
    return BipedEquations()


def pvec(params: dict | None = None) -> list[float]:
    return param_vector(PARAMS, PARAM_NAMES, params, "biped")


# ----------------------------------------------------------------- numerics (generated module)


def rhs(x, uu=(0.0, 0.0), params: dict | None = None) -> np.ndarray:
    """ẋ for x = [θ1, θ2, θ3, ω1, ω2, ω3], u = [u1, u2] (N·m)."""
    from . import biped_numeric as gen

    p = pvec(params)
    D = np.array(gen.mass(x, p)).reshape(3, 3)
    b = np.array(gen.bias(x, uu, p))
    return np.concatenate([x[3:], np.linalg.solve(D, b)])


def impact(x, params: dict | None = None) -> dict:
    """The impact at state x⁻ (before the leg swap) by the extended-coordinates solve.

    Returns ``omega`` (ω⁺ in the pre-swap labels), ``x_plus`` (Δ(x⁻), legs swapped, eq. 5),
    ``F`` = (F_T, F_N) the impulse on the swing foot (N·s), ``foot_v`` = velocity of the old
    stance foot (the new swing foot) just after.
    """
    from . import biped_numeric as gen

    p = pvec(params)
    De = np.array(gen.impact_De(x, p)).reshape(5, 5)
    E = np.array(gen.impact_E(x, p)).reshape(2, 5)
    A = np.zeros((7, 7))
    A[:5, :5], A[:5, 5:], A[5:, :5] = De, -E.T, E
    qd = np.concatenate([x[3:6], [0.0, 0.0]])
    sol = np.linalg.solve(A, np.concatenate([De @ qd, [0.0, 0.0]]))
    om = sol[:3]
    x_plus = np.array([x[1], x[0], x[2], om[1], om[0], om[2]])
    return {"omega": om, "x_plus": x_plus, "F": sol[5:], "foot_v": sol[3:5]}


def sigma(omega1_minus: float, theta1d: float, theta3d: float) -> np.ndarray:
    """σ(ω1⁻): the pre-impact state on S ∩ Z for outputs (6) (paper §V)."""
    return np.array([theta1d, -theta1d, theta3d, omega1_minus, -omega1_minus, 0.0])


# ----------------------------------------------------------------- code generation


def _subs_arrays(exprs, with_u=False, with_a=False):
    names = {**{P[k]: sp.Symbol(f"p[{i}]") for i, k in enumerate(PARAM_NAMES)},
             **{s: sp.Symbol(f"x[{i}]") for i, s in enumerate(th)},
             **{s: sp.Symbol(f"x[{i + 3}]") for i, s in enumerate(w)},
             xf: 0, yf: 0}
    if with_u:
        names.update({s: sp.Symbol(f"u[{i}]") for i, s in enumerate(u)})
    if with_a:
        names.update({s: sp.Symbol(f"a[{i}]") for i, s in enumerate(A_SYMS)})
        names[th1d] = sp.Symbol("a[8]")
    return [sp.sympify(e).subs(names) for e in exprs]


def _functions():
    """(name, args, expressions) of every generated function."""
    eqs = derive()
    h, Lfh, LgLfh, Lf2h = eqs.outputs()
    return (
        ("mass", "x, p", _subs_arrays(list(eqs.D))),
        ("bias", "x, u, p", _subs_arrays(list(eqs.bias()), with_u=True)),
        ("impact_De", "x, p", _subs_arrays(list(eqs.De))),
        ("impact_E", "x, p", _subs_arrays(list(eqs.E))),
        ("hzd_terms", "x, a, p", _subs_arrays([*h, *Lfh, *LgLfh, *Lf2h], with_a=True)),
    )


def python_source() -> str:
    out = ['"""GENERATED by plant_models/biped/derive.py from the sympy model -- do not edit.',
           "",
           f"p = [{', '.join(PARAM_NAMES)}]; x = [theta1..3, omega1..3]; u = [u1, u2];",
           f"a = [{', '.join(A_NAMES)}, theta1d] (eqs. 23-24).",
           "mass -> D row-major 3x3; bias -> B u - C w - G; impact_De 5x5, impact_E 2x5 row-major;",
           "hzd_terms -> [h1, h2, Lfh1, Lfh2, LgLfh (2x2 row-major), Lf2h1, Lf2h2].",
           '"""', "", "import math", "", ""]
    for name, args, exprs in _functions():
        reps, red = sp.cse(exprs, symbols=sp.numbered_symbols("c"))
        out.append(f"def {name}({args}):")
        out += [f"    {s} = {sp.pycode(e, fully_qualified_modules=True)}" for s, e in reps]
        out.append("    return [" + ", ".join(sp.pycode(e, fully_qualified_modules=True)
                                               for e in red) + "]")
        out += ["", ""]
    return "\n".join(out).rstrip() + "\n"


def c_source() -> str:
    parts = [f"""/* GENERATED by plant_models/biped/derive.py from the sympy model -- do not edit.
 * p = [{", ".join(PARAM_NAMES)}]
 * x = [theta1, theta2, theta3, omega1, omega2, omega3] (rad, rad/s); u = [u1, u2] (N.m)
 * biped_mass: D (3x3 row-major); biped_bias: B u - C w - G;
 * biped_impact_De (5x5), biped_impact_E (2x5): extended-coordinate impact matrices.
 */
#ifndef BIPED_GENERATED_H
#define BIPED_GENERATED_H
#include <math.h>

#define BIPED_N_PARAMS {len(PARAM_NAMES)}
"""]
    sigs = {"mass": "const double *x, const double *p", "bias":
            "const double *x, const double *u, const double *p",
            "impact_De": "const double *x, const double *p", "impact_E": "const double *x, const double *p"}
    for name, _, exprs in _functions():
        if name not in sigs:
            continue
        reps, red = sp.cse(exprs, symbols=sp.numbered_symbols("c"))
        lines = [f"static void biped_{name}({sigs[name]}, double *out) {{"]
        lines += [f"    const double {s} = {sp.ccode(e)};" for s, e in reps]
        lines += [f"    out[{i}] = {sp.ccode(e)};" for i, e in enumerate(red)]
        lines.append("}")
        parts.append("\n".join(lines) + "\n")
    parts.append("#endif\n")
    return "\n".join(parts)


def write_c(path: Path = HEADER) -> Path:
    path.write_text(c_source())
    return path


def write_py(path: Path = PYMODULE) -> Path:
    path.write_text(python_source())
    return path


def write_all() -> Path:
    write_py()
    return write_c()


if __name__ == "__main__":
    print(f"wrote {write_c()}")
    print(f"wrote {write_py()}")
