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

This module is the numeric side (parameters, equilibrium, linearisation, the generated
leg_numeric.py) and imports no sympy; the Lagrangian and the code generation live in
``symbolic.py``, whose names (``derive()``, ``th1``, ``P``, ``write_c`` ...) are reachable from
here too and import sympy on first use.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np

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


def _pvec(params: dict | None) -> list[float]:
    return param_vector(PARAMS, PARAM_NAMES, params, "leg")


@functools.lru_cache(maxsize=2)
def _lambdified(side: int = SIDE):
    """Numeric functions (rhs, jacobians, com_x). For the derived side they come from the
    generated module leg_numeric.py (no sympy at run time); for the other side, lambdify."""
    if side == SIDE:
        from . import leg_numeric as gen

        return gen.rhs, gen.jacobians, gen.com_x
    from . import symbolic

    return symbolic.lambdified(side)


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


def __getattr__(name: str):
    """The symbolic names (module docstring), imported with sympy when first asked for."""
    if name.startswith("__"):
        raise AttributeError(name)
    from . import symbolic

    try:
        return getattr(symbolic, name)
    except AttributeError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None


if __name__ == "__main__":
    from . import symbolic

    print(f"wrote {symbolic.write_c()}")
    print(f"wrote {symbolic.write_py()}")
