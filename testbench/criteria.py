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
* ``peak_torque`` — ``max |signal|`` (default ``plant.tau_knee``) is at most ``limit_nm``.
* ``no_fault`` — the run did not fault.

Values: recovery in s, max_deviation and settle in deg, peak_torque in N.m.

A criterion whose span the run does not cover (a recovery from a disturbance that ends at or
after the last sample, a window reaching past it, a settle window longer than the run, or a
run that faulted first) is *not evaluated*: its result has ``evaluated = False`` and
``passed = False``, so such a run is never a plain pass. Shortening a run with
``--set run.stop_time=...`` is accepted; a load-time warning names what will not be evaluated
(:func:`outside_run`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Mapping, Protocol, Sequence, Union

import numpy as np

from .errors import InputError, Problem
from .fields import Checker, Table, show
from .schedule import MAX_TIME_S, Disturbance, time_number


REST_WINDOW_S = 1.0  # recovery with band_around = "rest": the mean over this span before the start
BAND_AROUND = ("equilibrium", "rest")
KINDS = ("recovery", "max_deviation", "settle", "peak_torque", "no_fault")
KEYS: dict[str, tuple[str, ...]] = {
    "recovery": ("signals", "band_deg", "limit_s", "after", "or_next_disturbance", "band_around"),
    "max_deviation": ("signals", "window", "limit_deg"),
    "settle": ("signal", "target_deg", "tol_deg", "window_s", "target_nm", "tol_nm"),
    "peak_torque": ("signal", "limit_nm"),
    "no_fault": (),
}


@dataclass(frozen=True)
class Recovery:
    kind: ClassVar[str] = "recovery"
    name: str
    after: str  # the disturbance label
    signals: tuple[str, ...]
    band_deg: float
    limit_s: float
    or_next_disturbance: bool = False
    band_around: str = "equilibrium"  # or "rest" (module docstring)


@dataclass(frozen=True)
class MaxDeviation:
    kind: ClassVar[str] = "max_deviation"
    name: str
    signals: tuple[str, ...]
    limit_deg: float
    window: tuple[float, float] | None = None  # s; None: the whole recording


@dataclass(frozen=True)
class Settle:
    kind: ClassVar[str] = "settle"
    name: str
    signal: str
    tol_deg: float
    window_s: float
    target_deg: float | None = None  # None: the equilibrium; N·m when unit is "N.m"
    unit: str = "deg"  # "N.m": a torque (tol_nm, target_nm; tol_deg then holds N·m)


@dataclass(frozen=True)
class PeakTorque:
    kind: ClassVar[str] = "peak_torque"
    name: str
    limit_nm: float
    signal: str = "plant.tau_knee"


@dataclass(frozen=True)
class NoFault:
    kind: ClassVar[str] = "no_fault"
    name: str = "no_fault"


Criterion = Union[Recovery, MaxDeviation, Settle, PeakTorque, NoFault]


@dataclass(frozen=True)
class CriterionResult:
    name: str
    passed: bool
    value: float | None  # inf / nan / None mean "no value" (e.g. never recovered)
    limit: float | None
    message: str
    # False: the run did not cover what the criterion judges (its window, a disturbance's
    # end): it has not passed, and the message says why it could not be judged
    evaluated: bool = True

    def to_json(self) -> dict[str, Any]:
        def num(x: float | None) -> float | None:
            return x if x is not None and math.isfinite(x) else None

        return {"name": self.name, "passed": self.passed, "value": num(self.value),
                "limit": num(self.limit), "evaluated": self.evaluated}


def not_evaluated(name: str, limit: float | None, why: str) -> CriterionResult:
    """A criterion the run could not judge (never a pass)."""
    return CriterionResult(name, False, None, limit, f"not evaluated: {why}", evaluated=False)


class RecorderLike(Protocol):
    @property
    def t(self) -> np.ndarray: ...  # sample times, s

    def __getitem__(self, signal: str) -> np.ndarray: ...


# ------------------------------------------------------------------ parsing
def _short(signal: str) -> str:
    return signal.rpartition(".")[2]


def parse_criteria(items: list[Any], c: Checker, disturbances: tuple[Disturbance, ...] | None,
                   stop_time: float | None) -> tuple[Criterion, ...]:
    """Validate the [[criteria]] tables (problems go to ``c``). ``disturbances`` is None
    when the [[disturbance]] tables had problems (labels are then not checked)."""
    out: list[tuple[int, Criterion]] = []
    for i, raw in enumerate(items):
        prefix = f"criteria[{i}]"
        if not isinstance(raw, dict):
            c.bad(prefix, "a table", show(raw))
            continue
        every = tuple(dict.fromkeys(k for ks in KEYS.values() for k in ks))
        t = c.table(raw, prefix, ("kind", "name") + KEYS.get(raw.get("kind"), every))
        kind = t.string("kind", choices=KINDS)
        name = t.string("name", None)
        if kind is None:
            continue
        made: list[Criterion | None] = []
        if kind == "recovery":
            made = _recovery(t, name, disturbances, stop_time)
        elif kind == "max_deviation":
            signals, limit = _signals(t, "signals"), t.number("limit_deg", gt=0.0)
            window = _window(t, stop_time, "run.stop_time" in c.from_set)
            if None not in (signals, limit) and window is not False:
                w = f"_{window[0]:g}-{window[1]:g}s" if window else ""
                made = [MaxDeviation(name or "max_deviation_" + "_".join(map(_short, signals)) + w,
                                     signals, limit, window)]
        elif kind == "settle":
            sig = _signals(t, "signal")
            torque = "tol_nm" in raw or "target_nm" in raw
            tol = t.number("tol_nm" if torque else "tol_deg", gt=0.0)
            shortened = "run.stop_time" in c.from_set  # a longer window is not evaluated
            win = (time_number(t, "window_s", gt=0.0) if shortened
                   else t.number("window_s", gt=0.0, le=stop_time))
            target = t.number("target_nm" if torque else "target_deg", None)
            if torque and ("tol_deg" in raw or "target_deg" in raw):
                c.bad(f"{prefix}.tol_deg", "tol_nm/target_nm (a torque) or tol_deg/target_deg "
                      "(an angle), not both", show(raw.get("tol_deg", raw.get("target_deg"))))
            elif None not in (sig, tol, win):
                made = [Settle(name or f"settles_{_short(sig[0])}", sig[0], tol, win, target,
                               "N.m" if torque else "deg")]
        elif kind == "peak_torque":
            sig = _signals(t, "signal", "plant.tau_knee")
            limit = t.number("limit_nm", gt=0.0)
            if None not in (sig, limit):
                made = [PeakTorque(name or "peak_torque", limit, sig[0])]
        else:
            made = [NoFault(name or "no_fault")]
        out.extend((i, m) for m in made if m is not None)
    seen: dict[str, int] = {}
    for i, cr in out:
        if cr.name in seen:
            c.bad(f"criteria[{i}].name", f"a name unused by criteria[{seen[cr.name]}] "
                  "(set `name`)", repr(cr.name))
        seen.setdefault(cr.name, i)
    if disturbances is not None and stop_time is not None:
        skipped = outside_run([cr for _, cr in out], disturbances, stop_time)
        for i, cr in out:
            if cr.name in skipped:
                c.warn(f"criteria[{i}]", f"{cr.name} will not be evaluated: {skipped[cr.name]}")
    return tuple(cr for _, cr in out)


def _signals(t: Table, key: str, default: Any = None) -> tuple[str, ...] | None:
    sigs = t.strings(key, t.REQUIRED if default is None else default)
    if isinstance(sigs, str):
        sigs = (sigs,)
    if sigs is None:
        return None
    if key == "signal" and len(sigs) != 1:
        t.checker.bad(t.field(key), "one signal name", repr(list(sigs)))
        return None
    bad = [s for s in sigs if "." not in s.strip(".")]
    if bad:
        t.checker.bad(t.field(key), "signal names written 'component.signal'", repr(bad))
        return None
    return sigs


def _window(t: Table, stop: float | None, shortened: bool = False
            ) -> tuple[float, float] | None | bool:
    """The window, None when absent, False when bad (reported). ``shortened``: the stop time
    came from --set, so a window past it is accepted (and not evaluated)."""
    if "window" not in t.raw:
        return None
    w = t.raw["window"]
    ok = (isinstance(w, list) and len(w) == 2
          and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                  for x in w))
    if ok and 0 <= w[0] < w[1] <= MAX_TIME_S and (stop is None or shortened or w[1] <= stop):
        return float(w[0]), float(w[1])
    upper = (f" <= {MAX_TIME_S:g}" if shortened or stop is None
             else f" <= run.stop_time ({stop:g})")
    t.checker.bad(t.field("window"), f"[t0, t1] in seconds with 0 <= t0 < t1{upper}", repr(w))
    return False


def _recovery(t: Table, name: str | None, disturbances: tuple[Disturbance, ...] | None,
              stop: float | None) -> list[Criterion | None]:
    c = t.checker
    signals = _signals(t, "signals")
    band, limit = t.number("band_deg", gt=0.0), time_number(t, "limit_s", gt=0.0)
    or_next = t.boolean("or_next_disturbance", False)
    around = t.string("band_around", "equilibrium", choices=BAND_AROUND)
    after = t.strings("after", None)
    if disturbances is None or stop is None:
        return []
    # a disturbance that ends at or after run.stop_time (e.g. a run shortened by --set) has
    # nothing to recover from within the run: its result is "not evaluated" (never a pass),
    # rather than bad input or silence
    ending = {d.label for d in disturbances if d.end is not None}
    ends = {d.label: d for d in disturbances if d.end is not None}
    if after is None:
        labels = list(ends)
        if not ending:
            c.bad(t.field("after") if "after" in t.raw else t.prefix,
                  "a disturbance that ends before run.stop_time to recover from "
                  "(a pulse, or a sine or noise with a duration)", "none")
    else:
        labels = []
        known = {d.label for d in disturbances}
        for label in after:
            if label not in known:
                c.bad(t.field("after"), "a disturbance label: " + ", ".join(sorted(known)),
                      repr(label))
            elif label not in ending:
                c.bad(t.field("after"), "a disturbance that ends before run.stop_time",
                      f"{label!r}, which does not end")
            elif label in ends:
                labels.append(label)
    if None in (signals, band, limit, or_next, around):
        return []
    single = after is not None and len(after) == 1
    return [Recovery(name if name and single else f"{name}_{lb}" if name else
                     f"recovers_after_{lb}", lb, signals, band, limit, or_next, around)
            for lb in labels]


# ------------------------------------------------------------------ evaluation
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


def _uncovered(cr: Criterion, t_ns: np.ndarray, by_label: Mapping[str, Disturbance]
               ) -> str | None:
    """Why the recording ``t_ns`` does not cover what ``cr`` judges; None when it does."""
    if isinstance(cr, NoFault):
        return None
    if t_ns.size == 0:
        return "no samples (the run stopped before its first step)"
    last_ns = int(t_ns[-1])
    last = f"the run ends at t={last_ns * 1e-9:g} s"
    if isinstance(cr, Recovery):
        d = by_label[cr.after]
        if d.end_ns is not None and d.end_ns >= last_ns:
            return (f"no samples after {d.label} ended at t={d.end_ns * 1e-9:g} s ({last}; "
                    "nothing to recover from)")
    elif isinstance(cr, MaxDeviation) and cr.window is not None:
        if round(cr.window[1] * 1e9) > last_ns:
            return (f"its window [{cr.window[0]:g}, {cr.window[1]:g}] s reaches past the run "
                    f"({last})")
    elif isinstance(cr, Settle):
        if round(cr.window_s * 1e9) > last_ns - int(t_ns[0]):
            return f"its {cr.window_s:g} s window is longer than the run ({last})"
    return None


def outside_run(criteria: Sequence[Criterion], disturbances: Sequence[Disturbance],
                stop_time: float) -> dict[str, str]:
    """name -> why, for each criterion that a run reaching ``stop_time`` will not evaluate
    (its recording spans t = 0 to stop_time)."""
    t_ns = np.array([0, round(stop_time * 1e9)], dtype=np.int64)
    by_label = {d.label: d for d in disturbances}
    found = {}
    for cr in criteria:
        why = _uncovered(cr, t_ns, by_label)
        if why is not None:
            found[cr.name] = why
    return found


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
