"""The biped paper's printed formulas, typed in as printed, for comparison with derive.py.

Source: Grizzle, Abba, Plestan, "Proving Asymptotic Stability of a Walking Cycle for a Five
DOF Biped Robot Model" (CLAWAR 1999): Appendix eqs. (25)-(26) and the impact model, §III the
determinant of the decoupling matrix. Nothing here is used to simulate: tests compare these
expressions with :mod:`plant_models.biped.derive` and prove each erratum in README.md.
"""

from __future__ import annotations

import sympy as sp

from .derive import MH, MT, g, l, m, r, th, w

t1, t2, t3 = th
w1, w2, w3 = w

# eq. (25) as printed
L = ((sp.Rational(5, 8) * m + MH) * r**2 * w1**2 + sp.Rational(1, 8) * m * r**2 * w2**2
     + sp.Rational(1, 2) * MT * l**2 * w3**2
     - sp.Rational(1, 2) * m * r**2 * w1 * w2 * sp.cos(-t1 + t2)
     + MT * r * l * w1 * w3 * sp.cos(-t1 + t3)
     - g * (sp.Rational(3, 2) * m + MH + MT) * r * sp.cos(t1)
     + sp.Rational(1, 2) * g * m * r * sp.cos(t2) - g * MT * l * sp.cos(t3))

# eq. (26)
B = sp.Matrix([[-1, 0], [0, -1], [1, 1]])

# Appendix, biped impact model, as printed (omega_i^+ in the pre-swap labels)
den = -3 * m - 4 * MH - 2 * MT + 2 * m * sp.cos(2 * t1 - 2 * t2) + 2 * MT * sp.cos(-2 * t2 + 2 * t3)
w1_plus = (m * w1 - (4 * m + 4 * MH + 2 * MT) * w1 * sp.cos(2 * t1 - 2 * t2)
           + 2 * MT * w1 * sp.cos(2 * t1 - 2 * t3) + 2 * m * w2 * sp.cos(t1 - t2)) / den
w2_plus = (2 * MT * w1 * sp.cos(-t1 + 2 * t3 - t2) - (2 * m + 4 * MH + 2 * MT) * w1 * sp.cos(t1 - t2)
           + m * w2) / den
w3_plus = ((2 * m * r + 2 * MH * r + 2 * MT * r) * w1 * sp.cos(t3 + t1 - 2 * t2)
           - 2 * MH * r * w1 * sp.cos(-t1 + t3) - (2 * m * r + 2 * MT * r) * w1 * sp.cos(-t1 + t3)
           + m * r * w1 * sp.cos(-3 * t1 + 2 * t2 + t3) - r * m * w2 * sp.cos(-t2 + t3)
           - (3 * m * l + 4 * MH * l + 2 * MT * l) * w3 + 2 * m * l * w3 * sp.cos(2 * t1 - 2 * t2)
           + 2 * MT * l * w3 * sp.cos(-2 * t2 + 2 * t3)) / (l * den)

# §III: "the determinant of the decoupling matrix L_g L_f h is further computed to be"
det_decoupling = -r * (r * MH + r * m + r * MT + l * MT * sp.cos(t1 - t3))
