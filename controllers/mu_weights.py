"""The §5 weights of the leg's μ design (paper Fig. 3), as printed and as designed.

``Weights`` holds each SISO weight as (numerator, denominator) in descending powers;
``PRINTED`` is §5 as printed, ``DESIGN_WEIGHTS`` what ``testbench synth leg-mu`` designs with
(controllers/README.md says why each change). ``controllers/weights_file.py`` reads and writes
them as TOML.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

# ------------------------------------------------------------------- weights
Tf = tuple[tuple[float, ...], tuple[float, ...]]  # (numerator, denominator), descending powers


@dataclass(frozen=True)
class Weights:
    """The §5 weights. SISO weights as (num, den); W3, W6 diagonal lists; W7 constants."""

    W1: Tf = ((4.0, 14.6), (1.0, 194.0))
    W2: Tf = ((5.0, 0.0), (1.0, 5.0))
    Wp1: Tf = ((5.0, 74.0), (1.0, 1472.0))
    W5: Tf = ((5.0, 63.2), (1.0, 253.0))
    W3: tuple[Tf, Tf] = (((0.001, 5.0), (50.0, 1.0)), ((0.001, 0.5), (10.0, 1.0)))
    W6: tuple[Tf, Tf] = (((0.5, 8.66), (1.0, 0.11)), ((0.5, 0.867), (1.0, 0.043)))
    W7: tuple[float, float] = (0.000125, 0.000025)
    Wp2: float = 0.04  # uncertainty level on A(3,1), A(3,2), A(4,1), A(4,2)
    #: False: the printed Wp2, Wp3 (δA(i,j) = 0.04 δ, absolute, s⁻²); True: the text's "4 %
    #: multiplicative" (δA(i,j) = 0.04 A(i,j) δ). controllers/README.md: why printed.
    Wp2_relative: bool = False

    def to_json(self) -> dict:
        return {k: _lists(getattr(self, k)) for k in self.__dataclass_fields__}


def _lists(v):
    return [_lists(x) for x in v] if isinstance(v, tuple) else v


PRINTED = Weights()
#: the one change that makes μ < 1 possible, from the text of §5 (see controllers/README.md):
#: "W3 was chosen such that at low frequencies the system could reject a disturbance torque of
#: 0.5Nm on both links" — the printed link-1 DC gain is 5 (ten times that)
TEXT_W3 = (((0.001, 0.5), (100.0, 1.0)), ((0.001, 0.5), (100.0, 1.0)))


def pulse_shelf_w3(level: float = 0.5, corner: float = 0.1, shelf: float = 0.15,
                   hi: float = 10.0) -> Tf:
    """W3 for link 1 with the Fig. 6 pulses in the disturbance set, as one lag-lead:
    level · (s/z + 1)/((s/corner + 1)(s/hi + 1)), z = corner · level/shelf. The text's 0.5 N·m
    below ``corner``, then a shelf at ``shelf`` N·m from z (0.33 rad/s) to ``hi``.

    Why a shelf: the text's W3 alone puts the 0.5 N·m, 0.3 s pulse of Fig. 6 ("the maximum
    disturbance torque included in the design") 100× outside the set (|W3(j1)| = 0.005 N·m),
    and such designs are lost before they saturate. 0.15 = 0.5 N·m × 0.3 s, the pulse's area
    per second of its main lobe (1/(3 s) … 1/(0.1 s)). The same band built as a sum,
    0.5/(s/corner + 1) + 0.15 s/((s + 0.3)(s/10 + 1)) (the design kept as
    designs/leg_mu_band_sum.json), carried a second pole at 0.3 rad/s, and the loop kept the pair
    (0.1, 0.3) as a slow oscillation along the equilibrium family; this shape has the corner
    and ``hi`` as its only poles."""
    z = corner * level / shelf
    return ((level / z, level), tuple(float(x) for x in np.polymul([1 / corner, 1.0],
                                                                   [1 / hi, 1.0])))


#: the encoder's quantisation noise at its rms, q/√12 (uniform over one count), not one count
RMS_W7 = tuple(q / math.sqrt(12) for q in PRINTED.W7)
#: what `synth leg-mu` designs by default (controllers/README.md: why each change)
#: link 1's low-frequency corner: the text's 0.01 rad/s models disturbances lasting ~100 s, and
#: the controller then "rejects" a pulse for that long after it ended (a θ2 tail of 0.38° 8 s
#: after the 0.2 N·m pulse); 0.1 rad/s, the printed W3's own link-2 corner, cuts it
W3_LINK1_CORNER = 0.1
DESIGN_WEIGHTS = replace(PRINTED, W3=(pulse_shelf_w3(corner=W3_LINK1_CORNER), TEXT_W3[1]),
                         W2=((0.025, 0.0), (1.0, 5.0)), W7=RMS_W7)
CHANGES = ("W3: both links 0.5 N.m at DC (the text; printed link 1 is 5 N.m), corners 0.1 rad/s "
           "(link 1; the printed link-2 corner) and 0.01 rad/s (link 2, the text); link 1 then "
           "a shelf at 0.15 N.m from 0.33 to 10 rad/s: the 0.5 N.m, 0.3 s pulse of Fig. 6 "
           "inside the disturbance set",
           "W2: scaled by 0.005 (5s/(s+5) -> 0.025s/(s+5)); encoder noise through W2 alone "
           "forces gamma ~ 3.3 with the printed level",
           "W7: one count / sqrt(12), the rms of the quantisation error (printed: one count)")
DEFAULT_ITER, DEFAULT_POINTS = 5, 80

