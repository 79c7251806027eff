"""Recoveries after a disturbance (:func:`recovery_window`, :func:`late_excursion`) and the
deviation helpers every evaluation shares.

:func:`testbench.criteria.evaluate` judges a ``recovery`` criterion with :func:`_recover`;
``late_excursion`` says, for one that failed, which samples failed it after its deadline.
Both are re-exported by :mod:`testbench.criteria`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from .criteria_kinds import REST_WINDOW_S, CriterionResult, RecorderLike, Recovery, not_evaluated
from .errors import InputError, Problem
from .schedule import Disturbance


def _reference(cr: Recovery, rec: RecorderLike, t_ns: np.ndarray,
               equilibrium: Mapping[str, float], d: Disturbance) -> Mapping[str, float]:
    """What a recovery's band is around, per signal: the equilibrium, or (``"rest"``) the
    mean over the REST_WINDOW_S before ``d`` starts (from the first sample if the run is
    younger; the equilibrium if no sample precedes the start)."""
    if cr.band_around != "rest":
        return equilibrium
    i0 = int(np.searchsorted(t_ns, d.start_ns - round(REST_WINDOW_S * 1e9), "left"))
    i1 = int(np.searchsorted(t_ns, d.start_ns, "left"))
    if i1 <= i0:
        return equilibrium
    return {**equilibrium, **{s: float(np.mean(np.asarray(rec[s], float)[i0:i1]))
                              for s in cr.signals}}


def _eq(equilibrium: Mapping[str, float], signal: str, name: str) -> float:
    if signal not in equilibrium:
        raise InputError(Problem("<criteria>", f"{name}.signal", "a signal with a known "
                                 "equilibrium: " + ", ".join(equilibrium), repr(signal)))
    return equilibrium[signal]


def _deviation_deg(rec: RecorderLike, signals: Sequence[str], eq: Mapping[str, float],
                   name: str) -> np.ndarray:
    """(n_samples, n_signals) |signal - equilibrium| in degrees (NaN stays NaN)."""
    cols = [np.abs(np.asarray(rec[s], float) - _eq(eq, s, name)) for s in signals]
    return np.degrees(np.column_stack(cols))


def _worst(dev: np.ndarray, t_ns: np.ndarray, signals: Sequence[str]) -> tuple[float, str, float]:
    """(largest deviation, its signal, its time in s); NaN counts as the worst."""
    filled = np.where(np.isnan(dev), np.inf, dev)
    i, j = np.unravel_index(int(np.argmax(filled)), dev.shape)
    return float(dev[i, j]), signals[j], t_ns[i] * 1e-9



def recovery_window(cr: Recovery, d: Disturbance, disturbances: Sequence[Disturbance]
                    ) -> tuple[int, int, int | None]:
    """(end, deadline, next start or None) in ns: a recovery from ``d`` is judged on the
    samples from its end to the next disturbance's start (that sample included) or the end
    of the recording, and must be back inside the band by the deadline."""
    end_ns = d.end_ns
    assert end_ns is not None  # parse_criteria only names disturbances that end
    later = [o.start_ns for o in disturbances if o is not d and o.start_ns >= end_ns]
    next_ns = min(later) if later else None
    deadline = end_ns + round(cr.limit_s * 1e9)
    if cr.or_next_disturbance and next_ns is not None:
        deadline = min(deadline, next_ns)
    return end_ns, deadline, next_ns


@dataclass(frozen=True)
class Excursion:
    """Where a recovery went wrong: its samples outside the band from the deadline on."""

    from_s: float  # the first sample outside the band at or after the deadline
    to_s: float  # the last sample outside the band in the window
    worst_deg: float
    signal: str
    at_deadline: bool  # already outside at the deadline (slow, or upset just before it)


def late_excursion(cr: Recovery, rec: RecorderLike, equilibrium: Mapping[str, float],
                   disturbances: Sequence[Disturbance]) -> Excursion | None:
    """The samples that failed ``cr`` after its deadline (None when there are none: it
    passed, or failed for want of samples). A leg back inside the band in time but pushed
    out again later (a stall of the run, a bump) fails as surely as a slow one; this says
    which it was, and when."""
    d = next(o for o in disturbances if o.label == cr.after)
    _, deadline, next_ns = recovery_window(cr, d, disturbances)
    t_ns = np.rint(np.asarray(rec.t) * 1e9).astype(np.int64)
    i0 = int(np.searchsorted(t_ns, deadline, "left"))
    i1 = len(t_ns) if next_ns is None else int(np.searchsorted(t_ns, next_ns, "right"))
    if i1 <= i0:
        return None
    ref = _reference(cr, rec, t_ns, equilibrium, d)
    dev = _deviation_deg(rec, cr.signals, ref, cr.name)[i0:i1]
    outside = np.flatnonzero(~np.all(dev <= cr.band_deg, axis=1))  # NaN is outside
    if outside.size == 0:
        return None
    a, b = int(outside[0]), int(outside[-1])
    worst, sig, _ = _worst(dev[a:b + 1], t_ns[i0 + a:i0 + b + 1], cr.signals)
    return Excursion(float(t_ns[i0 + a]) * 1e-9, float(t_ns[i0 + b]) * 1e-9, worst, sig, a == 0)


def _recover(cr: Recovery, t_ns: np.ndarray, dev: np.ndarray, d: Disturbance,
             disturbances: Sequence[Disturbance]) -> CriterionResult:
    end_ns, deadline, next_ns = recovery_window(cr, d, disturbances)
    limit = (deadline - end_ns) * 1e-9
    i0 = int(np.searchsorted(t_ns, end_ns, "left"))
    i1 = len(t_ns) if next_ns is None else int(np.searchsorted(t_ns, next_ns, "right"))
    end_s = end_ns * 1e-9
    if i1 <= i0:
        return CriterionResult(cr.name, False, None, limit,
                               f"no samples after {d.label} ended at t={end_s:g} s")
    inside = np.all(dev[i0:i1] <= cr.band_deg, axis=1)  # NaN is outside
    outside = np.flatnonzero(~inside)
    band = f"±{cr.band_deg:g}° band"
    if outside.size == 0:
        value = float(t_ns[i0] - end_ns) * 1e-9
        return CriterionResult(cr.name, True, value, limit,
                               f"stayed inside the {band} after {d.label} ended at {end_s:g} s")
    last = int(outside[-1])
    closed_ns = int(t_ns[i1 - 1])  # the window's last sample: the next start, or the run's end
    if last == i1 - i0 - 1 and closed_ns < deadline and (next_ns is None or closed_ns < next_ns):
        return not_evaluated(cr.name, limit, f"still outside the {band} when the recording "
                             f"ended at t={closed_ns * 1e-9:g} s, before the deadline "
                             f"t={deadline * 1e-9:g} s")
    if last == i1 - i0 - 1:  # still outside when the window closes
        run_start = int(np.flatnonzero(inside[:last])[-1]) + 1 if inside[:last].any() else 0
        worst, sig, at = _worst(dev[i0 + run_start:i1], t_ns[i0 + run_start:i1], cr.signals)
        return CriterionResult(cr.name, False, math.inf, limit,
                               f"never back inside the {band} after {d.label} ended at "
                               f"{end_s:g} s: outside from t={t_ns[i0 + run_start] * 1e-9:.3f} s"
                               f" to t={t_ns[i1 - 1] * 1e-9:.3f} s, by up to {worst:.4g}° "
                               f"({sig} at t={at:.3f} s)")
    back_ns = int(t_ns[i0 + last + 1])
    value = (back_ns - end_ns) * 1e-9
    ok = back_ns <= deadline
    worst, sig, at = _worst(dev[i0:i0 + last + 1], t_ns[i0:i0 + last + 1], cr.signals)
    slowest = cr.signals[int(np.argmax(~(dev[i0 + last] <= cr.band_deg)))]
    return CriterionResult(cr.name, ok, value, limit,
                           f"back inside the {band} at t={back_ns * 1e-9:.3f} s, {value:.3f} s "
                           f"after {d.label} ended (deadline t={deadline * 1e-9:.3f} s; "
                           f"{slowest} last outside at t={t_ns[i0 + last] * 1e-9:.3f} s); "
                           f"at worst {worst:.4g}° off ({sig} at t={at:.3f} s)")
