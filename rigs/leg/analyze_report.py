"""The human-readable ``testbench analyze leg`` report: rich tables on stdout."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from rich.console import Console
from rich.table import Table

from rigs.leg.analyze_tf import PAPER_KEYS

if TYPE_CHECKING:
    from rigs.leg.analyze import LegAnalysis


def _f(x, digits: int = 6) -> str:
    if x is None:
        return "—"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "NO"
    if isinstance(x, (complex, np.complexfloating)):
        if abs(x.imag) <= 1e-12 * max(1.0, abs(x)):
            return _f(x.real, digits)
        if abs(x.real) <= 1e-12 * abs(x):
            return f"{x.imag:.{digits}g}j"
        return f"{x.real:.{digits}g}{x.imag:+.{digits}g}j"
    if isinstance(x, (int, np.integer)):
        return str(x)
    x = float(x)
    return "0" if x == 0 else f"{x:.{digits}g}"


def _list(xs, digits: int = 6) -> str:
    """Values joined; a set symmetric about the origin (Hamiltonian poles, even zeros) as ±x."""
    xs = np.asarray(xs)
    if np.iscomplexobj(xs) and len(xs) and np.allclose(np.sort_complex(xs), np.sort_complex(-xs),
                                                        rtol=1e-9, atol=1e-12):
        tol = 1e-12 * max(1.0, float(np.abs(xs).max()))
        half = [x for x in xs if x.real > tol or (abs(x.real) <= tol and x.imag > 0)]
        if 2 * len(half) == len(xs):
            return ", ".join("±" + _f(x, digits) for x in sorted(half, key=abs))
    return ", ".join(_f(x, digits) for x in xs)


def _matrix(m, digits: int = 5) -> str:
    m = np.atleast_2d(m)
    return "\n".join("[" + ", ".join(_f(v, digits) for v in row) + "]" for row in m)


def render(r: LegAnalysis, console: Console | None = None) -> None:
    console = console or Console()
    console.print(f"[bold]Leg at θ1o = {math.degrees(r.theta1o_rad):.4g}°[/]: "
                  f"θ2o = {math.degrees(r.theta2o_rad):.5g}° ({r.theta2o_rad:.6g} rad), "
                  f"Teq = {r.teq_nm:.6g} N·m")

    lin = Table(title="ẋ = A x + B u + E d   (x = θ1−θ1o, θ2−θ2o, ω1, ω2; u = T − Teq)")
    for col in ("", "x1", "x2", "x3", "x4", "u", "d1", "d2"):
        lin.add_column(col, justify="right")
    for i, name in enumerate(("ẋ1", "ẋ2", "ẋ3", "ẋ4")):
        lin.add_row(name, *(_f(v) for v in r.A[i]), _f(r.B[i, 0]), *(_f(v) for v in r.E[i]))
    console.print(lin)

    tf = Table(title="Transfer functions (python-control; closed form eqs. 7–8 corrected)")
    tf.add_column("")
    tf.add_column("G1 = θ1/u", justify="right")
    tf.add_column("G2 = θ2/u", justify="right")
    rows = [
        ("zeros", lambda t: _list(t.zeros)),
        ("poles", lambda t: _list(t.poles)),
        ("HF gain lim s²G", lambda t: _f(t.hf_gain)),
        ("HF gain, closed form", lambda t: _f(t.hf_gain_closed_form)),
        ("DC gain", lambda t: _f(t.dc_gain)),
        ("RHP zero z", lambda t: _f(t.rhp_zero)),
        ("FL RHS (eq. 10)", lambda t: _f(t.fl_integral_rhs)),
        ("closed form matches", lambda t: _f(t.closed_form_matches)
         + f" ({t.closed_form_max_rel_error:.1e})"),
    ]
    for label, get in rows:
        tf.add_row(label, get(r.G1), get(r.G2))
    console.print(tf)

    st = Table(title="Structure")
    st.add_column("")
    st.add_column("value", justify="right")
    st.add_row("open-loop poles", _list(r.open_loop_poles))
    st.add_row("eq. 6: h11 g12 − h12 g11", _f(r.eq6_value))
    st.add_row("rank controllability matrix", f"{r.ctrb_rank} / 4")
    st.add_row("rank observability matrix (C = [I 0])", f"{r.obsv_rank} / 4")
    if r.fmu is not None:
        st.add_row("FMU: max |A − A_fd|", f"{r.fmu.max_abs_diff_A:.2e}")
        st.add_row("FMU: max |B − B_fd|, |E − E_fd|",
                   f"{r.fmu.max_abs_diff_B:.2e}, {r.fmu.max_abs_diff_E:.2e}")
        st.add_row("FMU: |ẋ| at the equilibrium", f"{r.fmu.residual_at_equilibrium:.2e}")
        st.add_row(f"FMU matches (step {r.fmu.fd_step:g}, tol {r.fmu.tolerance:g})",
                   _f(r.fmu.matches))
    else:
        st.add_row("FMU cross-check", "skipped")
    console.print(st)

    pt = Table(title="The paper as printed vs corrected (printed formulas at the derived θ2o)")
    pt.add_column("quantity", no_wrap=True)
    pt.add_column("where", no_wrap=True)
    pt.add_column("printed", justify="right")
    pt.add_column("corrected", justify="right")
    pt.add_column("note")
    for key, (where, note) in PAPER_KEYS.items():
        p, c = r.paper_printed.get(key), r.paper_corrected.get(key)
        if isinstance(p, np.ndarray) and p.ndim == 2:
            ps, cs = _matrix(p), _matrix(c)
        elif isinstance(p, np.ndarray):
            ps, cs = _list(p, 5), _list(c, 5)
        else:
            ps, cs = _f(p), _f(c)
        pt.add_row(key, where, ps, cs, note)
    console.print(pt)
    render_loops(r, console)
    render_limit(r, console)


def render_limit(r: LegAnalysis, console: Console) -> None:
    """The torque limit on the linearised leg (rigs.leg.analyze_limit)."""
    lim = r.torque_limit
    if not lim:
        return
    lo, hi = lim["band_nm"]
    peaks = ", ".join(f"{m['duration_s']:g} s: {m['peak_nm']:.3g}" for m in lim["min_peak_nm"])
    console.print(f"Torque limit (u = τ − Teq in [{lo:.4g}, {hi:.4g}] N·m): least peak |u| any "
                  f"controller needs for a {lim['min_peak_nm'][0]['amplitude_nm']:g} N·m d1 "
                  f"pulse of {peaks} N·m")
    t = Table(title="Unsaturated response to the 0.5 N·m, 0.3 s pulse: does it stay recoverable?")
    for col in ("controller", "peak |u| N·m", "first over limit s", "leaves recoverable set s",
                "verdict"):
        t.add_column(col, justify="right")
    for c in lim["pulse_checks"]:
        t.add_row(c["controller"], _f(c["peak_nm"]), _f(c["first_over_limit_s"]),
                  _f(c["leaves_recoverable_s"]), c["verdict"])
    console.print(t)


def render_loops(r: LegAnalysis, console: Console) -> None:
    """Eq. (10) on the closed loops (rigs.leg.analyze_loop says which S and why)."""
    if not r.closed_loop_fl:
        return
    t = Table(title="Eq. (10) on the closed loop: S = e1/d1 (eq. 9), both angles fed back")
    t.add_column("")
    for c in r.closed_loop_fl:
        t.add_column(f"{c.controller}: {c.source}", justify="right")
    rows = [
        ("loop", lambda c: c.loop if c.sample_period_s is None
         else f"sampled, T = {c.sample_period_s:g} s (ω ≤ π/T)"),
        ("status", lambda c: c.status if c.reason is None else f"{c.status}: {c.reason}"),
        ("LHS ∫ log|S| 2z1/(z1²+ω²) dω", lambda c: _f(c.lhs)),
        ("RHS (eq. 10; sampled: its counterpart)", lambda c: _f(c.rhs)),
        ("LHS ≥ RHS", lambda c: _f(c.lhs_ge_rhs)),
        ("numerical tolerance", lambda c: _f(c.tolerance, 2)),
        ("RHP zeros of S (rad/s)", lambda c: _list(c.rhp_zeros_of_S, 5) or "none"),
        ("π Σ log|(q̄+z1)/(q−z1)| (Poisson–Jensen)", lambda c: _f(c.poisson_jensen)),
        ("LHS matches Poisson–Jensen", lambda c: _f(c.matches_poisson_jensen)),
    ]
    for label, get in rows:
        t.add_row(label, *(get(c) for c in r.closed_loop_fl))
    console.print(t)
    console.print("Eq. (10)'s RHS is the Poisson–Jensen sum with q = p1, p2, which holds for a "
                  "controller that measures θ1 only. With θ2 fed back too, K_eq = K1/(1 − G2 K2) "
                  "cancels p1, p2 in G1 K_eq and the zeros of S are the unstable poles of the "
                  "θ2-only loop: LHS ≥ RHS is then not guaranteed (rigs/leg/analyze_loop.py).")
