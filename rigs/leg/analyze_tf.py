"""The leg's two SISO channels (paper eqs. 7–8, 10) and the printed-vs-corrected table.

G1 = x1/u and G2 = x2/u come from the state space with python-control (``ss2tf``, slycot
invariant zeros, ``dcgain``); each is checked against the corrected closed form

    G1 = (−h12/Δ)(s² − g12/h12)/D(s),  G2 = (h11/Δ)(s² − g11/h11)/D(s),
    D(s) = s⁴ − (A31 + A42)s² + det A,  Δ = det h,  g = −∂G/∂θ (the paper's sign).

The paper prints no gain (−h12/Δ, h11/Δ) and A31 + A41 in D. The Freudenberg–Looze right-hand
side (eq. 10) is π log ∏ |(p̄i + z)/(pi − z)| over the RHP poles pi, for the real RHP zero z;
with two real RHP poles it is the paper's π log|(p1+z)(p2+z)/((p1−z)(p2−z))|.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from plant_models.leg import derive

STATES = ("theta1", "theta2", "omega1", "omega2")
C_OUT = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
#: state space (slycot, double precision) vs closed form; observed ~1e-14 with κ(A) ~ 10
CLOSED_FORM_RTOL = 1e-8


def frozen(a) -> np.ndarray:
    a = np.array(a)
    a.setflags(write=False)
    return a


def cpx(z) -> list[float]:
    """A complex number as JSON: [re, im]."""
    z = complex(z)
    return [z.real, z.imag]


def json_num(x) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def fl_integral_rhs(z: float | None, poles) -> float | None:
    """π log ∏ |(p̄ + z)/(p − z)| over the RHP poles; None without a real RHP zero, RHP poles,
    or when a pole sits on the zero (the integral is then unbounded)."""
    rhp = [complex(p) for p in poles if p.real > 0]
    if z is None or not rhp or any(p == z for p in rhp):
        return None
    value = math.pi * math.log(math.prod(abs((p.conjugate() + z) / (p - z)) for p in rhp))
    return value if math.isfinite(value) else None


def rhp_real_zero(zeros) -> float | None:
    real = [z.real for z in zeros if z.real > 0 and abs(z.imag) <= 1e-9 * abs(z)]
    return max(real) if real else None


@dataclass(frozen=True)
class TransferSummary:
    """One SISO channel u -> x_i from the state space, closed-form values alongside."""

    name: str
    output: str
    num: np.ndarray             # coefficients, highest power first; den is monic
    den: np.ndarray
    zeros: np.ndarray           # complex, sorted
    poles: np.ndarray           # complex, sorted
    hf_gain: float              # lim s→∞ s² G(s) (relative degree 2)
    hf_gain_closed_form: float  # −h12/Δ for G1, h11/Δ for G2
    dc_gain: float
    zero_squared_closed_form: float  # g12/h12 for G1, g11/h11 for G2
    rhp_zero: float | None
    rhp_poles: np.ndarray       # complex
    fl_integral_rhs: float | None
    closed_form_max_rel_error: float

    @property
    def closed_form_matches(self) -> bool:
        return self.closed_form_max_rel_error < CLOSED_FORM_RTOL

    def to_json(self) -> dict[str, Any]:
        return {
            "output": self.output, "num": self.num.tolist(), "den": self.den.tolist(),
            "zeros": [cpx(z) for z in self.zeros], "poles": [cpx(p) for p in self.poles],
            "hf_gain": json_num(self.hf_gain), "hf_gain_closed_form": self.hf_gain_closed_form,
            "dc_gain": json_num(self.dc_gain),
            "zero_squared_closed_form": self.zero_squared_closed_form,
            "rhp_zero": self.rhp_zero, "rhp_poles": [cpx(p) for p in self.rhp_poles],
            "fl_integral_rhs": self.fl_integral_rhs,
            "closed_form_max_rel_error": json_num(self.closed_form_max_rel_error),
            "closed_form_matches": self.closed_form_matches,
        }


def siso_summary(name: str, row: int, A: np.ndarray, B: np.ndarray, h: np.ndarray,
                 g: np.ndarray) -> TransferSummary:
    """u -> x_{row+1} (row 0: G1, row 1: G2)."""
    import control

    ss = control.ss(A, B, C_OUT[row:row + 1], 0)
    tf = control.ss2tf(ss)
    den = np.asarray(tf.den[0][0], dtype=float)
    num = np.trim_zeros(np.asarray(tf.num[0][0], dtype=float), "f") / den[0]
    den = den / den[0]
    zeros = np.sort_complex(np.asarray(ss.zeros(), dtype=complex))
    poles = np.sort_complex(np.asarray(ss.poles(), dtype=complex))
    hf_gain = float(num[0]) if len(den) - len(num) == 2 else math.nan
    dc_gain = float(np.real(control.dcgain(ss)))
    delta = np.linalg.det(h)
    if row == 0:
        k, z2 = -h[0, 1] / delta, g[0, 1] / h[0, 1]
    else:
        k, z2 = h[0, 0] / delta, g[0, 0] / h[0, 0]
    den_cf = np.array([1.0, 0.0, -(A[2, 0] + A[3, 1]), 0.0, np.linalg.det(A)])
    num_cf = k * np.array([1.0, 0.0, -z2])
    zeros_cf = np.sort_complex(np.array([1, -1]) * np.sqrt(complex(z2)))
    dc_cf = k * -z2 / den_cf[-1]
    errs = [np.abs(den - den_cf).max() / np.abs(den_cf).max() if len(den) == 5 else math.inf,
            np.abs(num - num_cf).max() / abs(k) if len(num) == 3 else math.inf,
            np.abs(zeros - zeros_cf).max() / abs(zeros_cf[0]) if len(zeros) == 2 else math.inf,
            abs(hf_gain - k) / abs(k) if math.isfinite(hf_gain) else math.inf,
            abs(dc_gain - dc_cf) / abs(dc_cf)]
    z = rhp_real_zero(zeros)
    return TransferSummary(
        name=name, output=STATES[row], num=frozen(num), den=frozen(den),
        zeros=frozen(zeros), poles=frozen(poles), hf_gain=hf_gain,
        hf_gain_closed_form=float(k), dc_gain=dc_gain, zero_squared_closed_form=float(z2),
        rhp_zero=z, rhp_poles=frozen(poles[poles.real > 0]),
        fl_integral_rhs=fl_integral_rhs(z, poles),
        closed_form_max_rel_error=float(max(errs)))


# ---------------------------------------------------------------- the paper as printed


@functools.lru_cache(maxsize=1)
def _paper_functions():
    """The printed formulas as one numpy function (θ1o, θ2o, p) -> dict; no derive() needed."""
    import sympy as sp

    from plant_models.leg import paper

    exprs = {"A": paper.A, "eq2_cos": paper.eq2_cos, "eq6": paper.eq6,
             "h11_of_theta1o": paper.H[0, 0].subs(derive.th2, paper.th1o),
             "g11": paper.g11, "g12": paper.g12, "h11": paper.h11, "h12": paper.h12,
             "W4": paper.h.inv() * paper.W4_map}
    p = tuple(derive.P[k] for k in derive.PARAM_NAMES)
    f = sp.lambdify((paper.th1o, paper.th2o, p), list(exprs.values()), "numpy")
    return lambda *a: dict(zip(exprs, f(*a)))


#: key -> (where in the paper, what the printed formula gets wrong)
PAPER_KEYS = {
    "theta2o_deg": ("eq. 2", "minus sign, Lc1x side; agree at 90° only"),
    "h11": ("eq. 4", "printed H11(θ1o); H11 depends on θ2"),
    "A32": ("eq. 5", "printed (h22 g12 − h12 g11)/Δ"),
    "G_den_s2_coeff": ("eqs. 7–8", "printed −(A31 + A41)"),
    "G_den_s0_coeff": ("eqs. 7–8", "det A with the printed A32"),
    "open_loop_poles": ("eqs. 7–8", "roots of the printed denominator"),
    "G1_hf_gain": ("eq. 7", "gain −h12/Δ missing"),
    "G2_hf_gain": ("eq. 8", "gain h11/Δ missing"),
    "G1_dc_gain": ("eq. 7", "gain and denominator"),
    "G2_dc_gain": ("eq. 8", "gain and denominator"),
    "G1_fl_integral_rhs": ("eq. 10", "with the printed poles"),
    "G2_fl_integral_rhs": ("eq. 10", "with the printed poles"),
    "eq6_value": ("eq. 6", "right as printed"),
    "E_lower": ("eq. 11", "printed W4: absolute-angle map"),
}


def paper_comparison(theta1o: float, th2o: float, params: dict[str, float], A: np.ndarray,
                     h: np.ndarray, eq6: float, G1: TransferSummary, G2: TransferSummary):
    """(printed, corrected): the PAPER_KEYS quantities from paper.py (at the derived θ2o, so
    each erratum shows on its own) and from this analysis."""
    pp = _paper_functions()(theta1o, th2o, [params[k] for k in derive.PARAM_NAMES])
    Ap = np.array(pp["A"], dtype=float)
    c = float(pp["eq2_cos"])
    den_p = [1.0, -(Ap[2, 0] + Ap[3, 0]), Ap[2, 0] * Ap[3, 1] - Ap[2, 1] * Ap[3, 0]]
    poles_p = np.sort_complex(np.concatenate(
        [np.sqrt(r) * np.array([1, -1]) for r in np.roots(den_p).astype(complex)]))
    z1sq, z2sq = float(pp["g12"] / pp["h12"]), float(pp["g11"] / pp["h11"])
    printed = {
        "theta2o_deg": math.degrees(math.acos(c) - theta1o) if abs(c) <= 1 else None,
        "h11": float(pp["h11_of_theta1o"]), "A32": float(Ap[2, 1]),
        "G_den_s2_coeff": den_p[1], "G_den_s0_coeff": den_p[2], "open_loop_poles": poles_p,
        "G1_hf_gain": 1.0, "G2_hf_gain": 1.0,
        "G1_dc_gain": -z1sq / den_p[2], "G2_dc_gain": -z2sq / den_p[2],
        "G1_fl_integral_rhs": fl_integral_rhs(math.sqrt(z1sq) if z1sq > 0 else None, poles_p),
        "G2_fl_integral_rhs": fl_integral_rhs(math.sqrt(z2sq) if z2sq > 0 else None, poles_p),
        "eq6_value": float(pp["eq6"]), "E_lower": np.array(pp["W4"], dtype=float),
    }
    corrected = {
        "theta2o_deg": math.degrees(th2o), "h11": float(h[0, 0]), "A32": float(A[2, 1]),
        "G_den_s2_coeff": float(-(A[2, 0] + A[3, 1])), "G_den_s0_coeff": float(np.linalg.det(A)),
        "open_loop_poles": np.sort_complex(np.linalg.eigvals(A).astype(complex)),
        "G1_hf_gain": G1.hf_gain, "G2_hf_gain": G2.hf_gain,
        "G1_dc_gain": G1.dc_gain, "G2_dc_gain": G2.dc_gain,
        "G1_fl_integral_rhs": G1.fl_integral_rhs, "G2_fl_integral_rhs": G2.fl_integral_rhs,
        "eq6_value": eq6, "E_lower": np.linalg.inv(h),
    }
    return printed, corrected


def table_json(d: dict[str, Any]) -> dict[str, Any]:
    """A paper_comparison dict as JSON: complex arrays as [re, im] pairs, matrices as lists."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, np.ndarray):
            out[k] = [cpx(z) for z in v] if np.iscomplexobj(v) else v.tolist()
        else:
            out[k] = json_num(v) if isinstance(v, float) else v
    return out
