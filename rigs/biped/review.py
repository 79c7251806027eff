"""Step analysis of a biped log: steps, step periods, the Poincaré sequence ω1⁻ and whether
it converges.

Built against the outputs the biped issue documents for ``Biped.fmu`` (an impact counter,
the time of the last impact, ω1⁻ just before it), before that FMU exists: the names below are
the ones looked for, in order. Because the FMU locates each impact inside its step, the
impact time and ω1⁻ are read from those outputs, not from the sample grid: the counter only
says in which sample an impact happened.

Convergence (paper §V: a fixed point ω* of λ is asymptotically stable when |λ′(ω*)| < 1):
with δk = ω(k+1) − ω(k), the contraction ratio (≈ λ′(ω*)) is estimated as the median of the
last four δ(k+1)/δk whose steps are both above ``NOISE``, and the fixed point by Aitken's Δ²
on the last three values.
The sequence "converged" when the last |δ| is below ``TOL`` rad/s.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from testbench.log.logread import ChannelData

COUNTER = ("impacts", "impact_count", "impact_counter", "n_impacts")
T_IMPACT = ("t_impact", "t_last_impact", "last_impact_time", "impact_time")
OMEGA1_MINUS = ("omega1_minus", "omega1_pre", "omega1_pre_impact", "omega1m")
#: what review parses of a biped plant channel (the rest of the state is not used)
FIELDS = (*COUNTER, *T_IMPACT, *OMEGA1_MINUS, "theta1", "theta2", "theta3", "omega1", "omega3",
          "u1", "u2")
SETTLES = False  # a walking robot has no equilibrium to settle to: review shows no settle row
TOL = 1e-3  # rad/s: a sampled controller leaves ω1⁻ wandering by ~1e-4 (biped issue, §3)
NOISE = 1e-4  # rad/s: steps smaller than this say nothing about the slope


def fields(outputs) -> set[str]:
    """The plant fields review must parse for this extension: the biped's, when the plant
    has an impact counter (testbench/log/review.py calls it for every rig)."""
    return set(FIELDS) if any(c in outputs for c in COUNTER) else set()


def _pick(outputs: dict[str, np.ndarray], names: tuple[str, ...]) -> np.ndarray | None:
    for n in names:
        if n in outputs:
            return outputs[n]
    return None


def impacts(plant: ChannelData) -> tuple[np.ndarray, np.ndarray] | None:
    """(impact times in s, ω1⁻ at each impact), or None when the log is not a biped's."""
    counter = _pick(plant.outputs, COUNTER)
    if counter is None:
        return None
    c = np.nan_to_num(counter, nan=-1.0)
    hit = np.flatnonzero(np.diff(c) > 0) + 1  # the sample after which the counter grew
    t_imp = _pick(plant.outputs, T_IMPACT)
    w_minus = _pick(plant.outputs, OMEGA1_MINUS)
    times = t_imp[hit] if t_imp is not None else plant.t_ns[hit] * 1e-9
    omegas = w_minus[hit] if w_minus is not None else np.full(len(hit), np.nan)
    return np.asarray(times, float), np.asarray(omegas, float)


def convergence(seq: np.ndarray) -> dict[str, Any]:
    w = seq[np.isfinite(seq)]
    out: dict[str, Any] = {"tol": TOL, "converged": False, "last_delta": None,
                           "ratio": None, "fixed_point": None, "verdict": ""}
    if len(w) < 3:
        out["verdict"] = f"too few impacts ({len(w)}) to judge"
        return out
    d = np.diff(w)
    out["last_delta"] = float(d[-1])
    # δ(k+1)/δk estimates λ′(ω*) once the sequence is near ω*, but only while both steps
    # stand clear of the noise a sampled controller leaves (~1e-4 rad/s): the last few such
    ratios = [d[k + 1] / d[k] for k in range(len(d) - 1)
              if abs(d[k]) > NOISE and abs(d[k + 1]) > NOISE]
    if not ratios and len(d) > 1 and d[-2] != 0:  # a sequence that starts within the noise
        ratios = [d[-1] / d[-2]]
    if ratios:
        out["ratio"] = float(np.median(ratios[-4:]))
    a, b, c = w[-3:]
    den = (c - b) - (b - a)
    out["fixed_point"] = float(c - (c - b) ** 2 / den) if den != 0 else float(c)
    out["converged"] = bool(abs(d[-1]) < TOL)
    r = out["ratio"]
    if out["converged"]:
        out["verdict"] = (f"converged: last |δ| {abs(d[-1]):.2e} < {TOL:g} rad/s, ω* ≈ "
                          f"{out['fixed_point']:.4f} rad/s" +
                          (f", ratio {r:.3f}" if r is not None else ""))
    elif r is not None and abs(r) < 1:
        out["verdict"] = (f"contracting (ratio {r:.3f}) but not yet within {TOL:g} rad/s: "
                          f"ω* ≈ {out['fixed_point']:.4f} rad/s")
    else:
        out["verdict"] = "not converging" + (f" (ratio {r:.3f})" if r is not None else "")
    return out


def analyze(plant: ChannelData) -> dict[str, Any] | None:
    """The ``biped`` part of the review, or None for a log without an impact counter."""
    found = impacts(plant)
    if found is None:
        return None
    times, omegas = found
    periods = np.diff(times)

    def num(x: float) -> float | None:
        return float(x) if math.isfinite(x) else None

    return {
        "steps": int(len(times)),
        "impact_times_s": [num(t) for t in times],
        "period_s": {"values": [num(p) for p in periods],
                     "mean": num(float(np.mean(periods))) if len(periods) else None,
                     "last": num(float(periods[-1])) if len(periods) else None},
        "omega1_minus": [num(w) for w in omegas],
        "convergence": convergence(omegas),
    }


def figure(plt, report: dict[str, Any], plant: ChannelData):
    """``review --plot`` of a biped log (rigs/biped/review_figure.py)."""
    from .review_figure import figure as draw

    return draw(plt, report, plant)


def table(b: dict[str, Any]):
    """The text review's table of the ``biped`` part (testbench/log/review_table.py)."""
    from rich.table import Table

    t = Table(title="biped steps (Poincaré sequence ω1⁻)", show_header=False, box=None)
    t.add_column(style="bold")
    t.add_column()
    t.add_row("steps", str(b["steps"]))
    if b["period_s"]["mean"] is not None:
        t.add_row("step period", f"mean {b['period_s']['mean']:.4f} s, last "
                                 f"{b['period_s']['last']:.4f} s")
    seq = b["omega1_minus"]
    if seq:
        shown = ", ".join(f"{w:.4f}" for w in seq[:6]) + (" …" if len(seq) > 6 else "")
        t.add_row("ω1⁻ (rad/s)", shown)
    t.add_row("convergence", b["convergence"]["verdict"])
    return t
