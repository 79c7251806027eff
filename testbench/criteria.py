"""Pass/fail criteria, evaluated on a recording after the run.

Kinds (angles in degrees where the key says ``_deg``; deviations are ``|signal - equilibrium|``):

* ``recovery`` — after a disturbance ends (each one that ends before the run stops, or only
  those named by ``after``), the time until every listed signal is back inside ``band_deg`` and
  *stays* there until the next disturbance starts (or the recording ends). Passes if that time
  is at most ``limit_s``; with ``or_next_disturbance = true`` the deadline is
  ``min(end + limit_s, start of the next disturbance)``. One entry yields one result per
  disturbance, named ``recovers_after_<label>`` (or ``<name>_<label>`` without ``after``).
  ``band_around``: ``"equilibrium"`` (default: the band is around the equilibrium) or
  ``"rest"``: around where each signal rested before the disturbance, its mean over the
  REST_WINDOW_S before the disturbance starts. "Returns to where it was" is the paper's
  measure on the real leg, which rested off the equilibrium (89.78°, −3.15°: friction) and
  "returns to equilibrium in 7 seconds" after each pulse (§5); it separates disturbance
  rejection from a steady-state offset (a leg whose parameters differ from the controller's
  model, a controller without integral action).
* ``max_deviation`` — the largest deviation of the signals over ``window = [t0, t1]`` s
  (default: the whole run) is at most ``limit_deg``.
* ``settle`` — the mean over the last ``window_s`` seconds is within ``tol_deg`` of
  ``target_deg`` (default: the equilibrium). A torque (``controller.tau``, ``plant.tau_knee``)
  takes ``tol_nm`` / ``target_nm`` instead; its equilibrium is the simulated leg's Teq(p).
* ``peak_torque`` — ``max |signal|`` is at most ``limit_nm``. ``signal`` is required unless
  the scenario's rig gives a default (:attr:`testbench.rig.Rig.criteria_defaults`; the leg's
  is ``plant.tau_knee``).
* ``no_fault`` — the run did not fault.

Values: recovery in s, max_deviation and settle in deg, peak_torque in N.m.

The code is in three modules, all re-exported here (import from ``testbench.criteria``):
``criteria_kinds`` (the dataclasses, results, and the span of a run each needs),
``criteria_parse`` (the ``[[criteria]]`` tables) and ``criteria_recovery`` (recoveries and the
deviation helpers); this module evaluates.

A criterion whose span the run does not cover (a recovery from a disturbance that ends at or
after the last sample, a window reaching past it, a settle window longer than the run, or a
run that faulted first) is *not evaluated*: its result has ``evaluated = False`` and
``passed = False``, so such a run is never a plain pass. Shortening a run with
``--set run.stop_time=...`` is accepted; a load-time warning names what will not be evaluated
(:func:`outside_run`).
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from .criteria_kinds import (BAND_AROUND, KEYS, KINDS, REST_WINDOW_S, Criterion,
                             CriterionResult, MaxDeviation, NoFault, PeakTorque, RecorderLike,
                             Recovery, Settle, _uncovered, not_evaluated, outside_run)
from .criteria_parse import parse_criteria
from .criteria_recovery import (Excursion, _deviation_deg, _eq, _recover, _reference, _worst,
                                late_excursion, recovery_window)
from .errors import Problem
from .schedule import Disturbance

__all__ = ["BAND_AROUND", "KEYS", "KINDS", "REST_WINDOW_S", "Criterion", "CriterionResult",
           "Excursion", "MaxDeviation", "NoFault", "PeakTorque", "RecorderLike", "Recovery",
           "Settle", "check_signals", "evaluate", "late_excursion", "not_evaluated",
           "outside_run", "parse_criteria", "recovery_window"]


def check_signals(criteria: Sequence[Criterion], signals: Sequence[str],
                  equilibrium: Mapping[str, float], file: str = "<scenario>") -> list[Problem]:
    """Problems with criteria signals that the recording will not have (call before a run)."""
    problems = []
    have = set(signals)
    for cr in criteria:
        names = getattr(cr, "signals", None) or ((cr.signal,) if hasattr(cr, "signal") else ())
        for s in names:
            if s not in have:
                problems.append(Problem(file, f"{cr.name}.signal",
                                        "a recorded signal: " + ", ".join(signals), repr(s)))
            elif not isinstance(cr, PeakTorque) and s not in equilibrium:
                problems.append(Problem(file, f"{cr.name}.signal", "a signal with a known "
                                        "equilibrium: " + ", ".join(equilibrium), repr(s)))
    return problems


def evaluate(criteria: Sequence[Criterion], rec: RecorderLike, equilibrium: Mapping[str, float],
             disturbances: Sequence[Disturbance], fault: bool) -> list[CriterionResult]:
    """One result per criterion, in order. ``equilibrium`` maps signals to radians."""
    t_ns = np.rint(np.asarray(rec.t) * 1e9).astype(np.int64)
    by_label = {d.label: d for d in disturbances}
    results = []
    for cr in criteria:
        why = _uncovered(cr, t_ns, by_label)
        if why is not None:
            results.append(not_evaluated(cr.name, _limit(cr, by_label, disturbances), why))
        elif isinstance(cr, NoFault):
            results.append(CriterionResult(cr.name, not fault, None, None,
                                           "the run faulted" if fault else "no fault"))
        elif isinstance(cr, PeakTorque):
            results.append(_peak(cr, t_ns, np.abs(np.asarray(rec[cr.signal], float))))
        elif isinstance(cr, Settle):
            x = np.asarray(rec[cr.signal], float)
            target = (cr.target_deg if cr.unit == "N.m" else math.radians(cr.target_deg)) \
                if cr.target_deg is not None else _eq(equilibrium, cr.signal, cr.name)
            results.append(_settle(cr, t_ns, x, target))
        elif isinstance(cr, MaxDeviation):
            results.append(_max_dev(cr, t_ns, _deviation_deg(rec, cr.signals, equilibrium,
                                                             cr.name)))
        else:
            d = by_label[cr.after]
            dev = _deviation_deg(rec, cr.signals, _reference(cr, rec, t_ns, equilibrium, d),
                                 cr.name)
            results.append(_recover(cr, t_ns, dev, d, disturbances))
    return results


_LIMIT_FIELD = {"max_deviation": "limit_deg", "settle": "tol_deg", "peak_torque": "limit_nm"}


def _limit(cr: Criterion, by_label: Mapping[str, Disturbance],
           disturbances: Sequence[Disturbance]) -> float | None:
    if isinstance(cr, Recovery):
        end_ns, deadline, _ = recovery_window(cr, by_label[cr.after], disturbances)
        return (deadline - end_ns) * 1e-9
    key = _LIMIT_FIELD.get(cr.kind)
    return getattr(cr, key) if key else None



def _peak(cr: PeakTorque, t_ns: np.ndarray, mag: np.ndarray) -> CriterionResult:
    if mag.size == 0:
        return CriterionResult(cr.name, False, None, cr.limit_nm, "no samples")
    value, _, at = _worst(mag[:, None], t_ns, (cr.signal,))
    ok = bool(value <= cr.limit_nm)
    return CriterionResult(cr.name, ok, value, cr.limit_nm,
                           f"peak |{cr.signal}| {value:.4g} N.m at t={at:.3f} s "
                           f"({'within' if ok else 'over'} {cr.limit_nm:g} N.m)")


def _settle(cr: Settle, t_ns: np.ndarray, x: np.ndarray, target: float) -> CriterionResult:
    if x.size == 0:
        return CriterionResult(cr.name, False, None, cr.tol_deg, "no samples")
    i0 = int(np.searchsorted(t_ns, t_ns[-1] - round(cr.window_s * 1e9), "left"))
    mean = float(np.mean(x[i0:]))
    if cr.unit == "N.m":
        value = abs(mean - target)
        ok = bool(value <= cr.tol_deg)
        return CriterionResult(cr.name, ok, value, cr.tol_deg,
                               f"{cr.signal} averages {mean:.4f} N.m over the last {cr.window_s:g}"
                               f" s, {value:.4g} N.m from the target {target:.4f} N.m "
                               f"(tolerance {cr.tol_deg:g} N.m)")
    value = abs(math.degrees(mean - target))
    ok = bool(value <= cr.tol_deg)
    return CriterionResult(cr.name, ok, value, cr.tol_deg,
                           f"{cr.signal} averages {math.degrees(mean):.4f}° over the last "
                           f"{cr.window_s:g} s, {value:.4g}° from the target "
                           f"{math.degrees(target):.4f}° (tolerance {cr.tol_deg:g}°)")


def _max_dev(cr: MaxDeviation, t_ns: np.ndarray, dev: np.ndarray) -> CriterionResult:
    if cr.window is None:
        i0, i1 = 0, len(t_ns)
    else:
        i0 = int(np.searchsorted(t_ns, round(cr.window[0] * 1e9), "left"))
        i1 = int(np.searchsorted(t_ns, round(cr.window[1] * 1e9), "right"))
    if i1 <= i0:
        return CriterionResult(cr.name, False, None, cr.limit_deg, "no samples in the window")
    value, sig, at = _worst(dev[i0:i1], t_ns[i0:i1], cr.signals)
    ok = bool(value <= cr.limit_deg)
    return CriterionResult(cr.name, ok, value, cr.limit_deg,
                           f"largest deviation {value:.4g}° ({sig} at t={at:.3f} s), "
                           f"limit {cr.limit_deg:g}°")
