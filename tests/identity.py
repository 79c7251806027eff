"""Numeric identity testing for the derivation tests (leg and biped).

``zero(expr)`` is true when a sympy expression vanishes identically, judged at random
points of all its free symbols (|value| < 1e-9). This replaces ``sympy.simplify`` (minutes
on these trigonometric expressions) with milliseconds; five random points in [0.3, 2]
make an accidental zero of a non-zero trigonometric expression practically impossible.
"""

from __future__ import annotations

import numpy as np
import sympy as sp


def zero(expr, trials: int = 5, rng: np.random.Generator | None = None) -> bool:
    rng = rng if rng is not None else np.random.default_rng(7)
    expr = sp.sympify(expr)
    syms = sorted(expr.free_symbols, key=str)
    if not syms:
        return abs(complex(expr)) < 1e-9
    f = sp.lambdify(syms, expr, "math")
    return all(abs(f(*rng.uniform(0.3, 2.0, len(syms)))) < 1e-9 for _ in range(trials))
