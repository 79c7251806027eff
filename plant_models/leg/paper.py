"""The leg paper's printed equations, typed in as printed (typos included), for comparison.

Source: Pannu, Becker, Kazerooni, "Stability of a One Legged Robot using μ-Synthesis",
§2 (eqs. 1–8) and §4 (eq. 11). Nothing here is used to simulate: tests compare these
expressions term by term with :mod:`plant_models.leg.derive` and prove each erratum
listed in README.md.
"""

from __future__ import annotations

import sympy as sp

from .derive import I1, I2, Im, L1, Lc1x, Lc1y, Lc2, M1, M2, g, n, th1, th2, w1, w2

th1o, th2o = sp.symbols("theta1o theta2o")

# eq. (1) as printed
H = sp.Matrix([
    [I1 + I2 + M1 * (Lc1x**2 + Lc1y**2) + M2 * (L1**2 + Lc2**2 + 2 * L1 * Lc2 * sp.cos(th2)),
     I2 + M2 * (Lc2**2 + L1 * Lc2 * sp.cos(th2))],
    [I2 + M2 * (Lc2**2 + L1 * Lc2 * sp.cos(th2)), I2 + n**2 * Im + M2 * Lc2**2],
])
_h = M2 * L1 * Lc2 * sp.sin(th2)
C = sp.Matrix([[-2 * _h * w1, -_h * w2], [-_h * w1, 0]])
# G1's parentheses are unbalanced as printed; read with M1 g multiplying the first bracket
G = sp.Matrix([
    M1 * g * (Lc1y * sp.cos(th1) + Lc1x * sp.sin(th1)) + M2 * g * L1 * sp.cos(th1)
    + M2 * g * Lc2 * sp.cos(th1 + th2),
    M2 * g * Lc2 * sp.cos(th1 + th2),
])

# eq. (2): cos(θ1o+θ2o) as printed, and eq. (3)
eq2_cos = ((M1 * Lc1y + M2 * L1) * sp.cos(th1o) + M1 * Lc1x * sp.sin(th1o)) / (M2 * Lc2)
eq3_Teq = M2 * g * Lc2 * sp.cos(th1o + th2o)

# eq. (4): h11 = H11(θ1o) as printed (H11 depends on θ2 only); g1, g2 as printed
h = H.subs(th2, th2o)
g1 = (M1 * g * (Lc1y * sp.sin(th1o) + Lc1x * sp.cos(th1o)) + M2 * g * L1 * sp.sin(th1o)
      + M2 * g * Lc2 * sp.sin(th1o + th2o))
g2 = M2 * g * Lc2 * sp.sin(th1o + th2o)
# the A matrix uses g11, g12; read g11 = g1 and g12 = g2 (g is the 2×2 stiffness, g21 = g22 = g12)
g11, g12 = g1, g2
h11, h12, h22 = h[0, 0], h[0, 1], h[1, 1]
Delta = h11 * h22 - h12**2

# eq. (5) as printed
A = sp.Matrix([
    [0, 0, 1, 0],
    [0, 0, 0, 1],
    [(h22 * g11 - h12 * g12) / Delta, (h22 * g12 - h12 * g11) / Delta, 0, 0],
    [(h11 * g12 - h12 * g11) / Delta, (h11 * g12 - h12 * g12) / Delta, 0, 0],
])
B = sp.Matrix([0, 0, -h12 / Delta, h11 / Delta])

# eq. (6): controllable iff this is non-zero
eq6 = h11 * g12 - h12 * g11

s = sp.Symbol("s")
# eqs. (7), (8) as printed (no gain; A(4,1) in the denominator)
# det(A) of [[0, I], [M, 0]] is det(M); written out, since a symbolic 4×4 det is slow
_detA = A[2, 0] * A[3, 1] - A[2, 1] * A[3, 0]
_den = s**4 - (A[2, 0] + A[3, 0]) * s**2 + _detA
G1 = (s**2 - g12 / h12) / _den
G2 = (s**2 - g11 / h11) / _den

# eq. (11): W4 = h⁻¹ [[1, −1], [0, 1]]
W4_map = sp.Matrix([[1, -1], [0, 1]])
