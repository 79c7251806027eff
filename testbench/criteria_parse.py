"""Parsing the ``[[criteria]]`` tables of a scenario into criteria (:func:`parse_criteria`).

The kinds and their keys are described in :mod:`testbench.criteria`, which re-exports
:func:`parse_criteria`. A key's default that belongs to a robot (the leg's torque signal of
``peak_torque``) comes from its rig, in ``defaults`` (:attr:`testbench.rig.Rig.criteria_defaults`);
without one, the key is required.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from .criteria_kinds import (BAND_AROUND, KEYS, KINDS, Criterion, MaxDeviation, NoFault,
                             PeakTorque, Recovery, Settle, outside_run)
from .fields import Checker, Table, show
from .schedule import MAX_TIME_S, Disturbance, time_number


def _short(signal: str) -> str:
    return signal.rpartition(".")[2]


def parse_criteria(items: list[Any], c: Checker, disturbances: tuple[Disturbance, ...] | None,
                   stop_time: float | None,
                   defaults: Mapping[str, Mapping[str, Any]] | None = None
                   ) -> tuple[Criterion, ...]:
    """Validate the [[criteria]] tables (problems go to ``c``). ``disturbances`` is None
    when the [[disturbance]] tables had problems (labels are then not checked).
    ``defaults``: kind -> key -> value for keys a table may leave out (a rig's, e.g. the
    leg's ``{"peak_torque": {"signal": "plant.tau_knee"}}``); a key without one is required."""
    defaults = defaults or {}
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
            sig = _signals(t, "signal", defaults.get("peak_torque", {}).get("signal"))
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

