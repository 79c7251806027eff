"""The Monte Carlo's report (testbench/montecarlo.py): the samples summed up as the
``--json`` object (:func:`summarise`) and as the text summary on stderr (:func:`_print_summary`):
how many passed, fell, faulted, which criteria the failed runs missed, the worst run."""

from __future__ import annotations

import math
import re
import sys
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .montecarlo import Plan


# ------------------------------------------------------------------ summary
def _badness(s: dict) -> tuple:
    """Sort key, worst last: failed before passed, faults worst, then a fall (the earliest
    worst), then most criteria failed, then the largest deviation."""
    dev = [v if v is not None else math.inf for v in s["max_dev_deg"].values()] or [math.inf]
    failed = sum(not c["passed"] for c in s["criteria"])
    fell = s.get("fell_at_s")
    return (s["outcome"] != "passed", s["outcome"] in ("fault", "link_lost", "bad_input"),
            fell is not None, -fell if fell is not None else 0.0, failed, max(dev))


def summarise(p: Plan, samples: list[dict], wall_s: float) -> dict[str, Any]:
    passed = sum(s["outcome"] == "passed" for s in samples)
    faults = sum(s["outcome"] in ("fault", "link_lost") for s in samples)
    by_criterion: dict[str, int] = {}
    for s in samples:
        for c in s["criteria"]:
            if not c["passed"]:
                by_criterion[c["name"]] = by_criterion.get(c["name"], 0) + 1
    worst = max(samples, key=_badness) if samples else None
    failed_runs = [{"index": s["index"], "outcome": s["outcome"], "missed": _missed(s),
                    "fell_at_s": s.get("fell_at_s"),
                    "linear_growth_rad_s": s.get("linear_growth_rad_s")}
                   for s in samples if s["outcome"] != "passed"]
    groups: dict[tuple[str, ...], list[int]] = {}
    for f in failed_runs:
        groups.setdefault(tuple(f["missed"]), []).append(f["index"])
    fell = [s["fell_at_s"] for s in samples if s.get("fell_at_s") is not None]
    rates = [s.get("linear_growth_rad_s") for s in samples]
    unstable = [s for s, r in zip(samples, rates) if r is not None and r > 0]
    return {"scenario": p.scenario, "runs": p.runs, "passed": passed,
            "failed": len(samples) - passed, "faults": faults, "spread": p.spread,
            "params": list(p.params), "seed": p.seed, "sets": list(p.sets), "design": p.design,
            "nominal": {k: p.nominal[k] for k in p.params},
            "fell": len(fell), "fell_before_s": _quantiles(fell),
            "fall_deg": p.fall_deg if math.isfinite(p.fall_deg) else None,
            "linear_unstable": (None if all(r is None for r in rates) else len(unstable)),
            "linear_unstable_fell": (None if all(r is None for r in rates) else
                                     sum(s.get("fell_at_s") is not None for s in unstable)),
            "failures_by_criterion": by_criterion, "failed_runs": failed_runs,
            "missed_groups": [{"missed": list(k), "runs": v} for k, v in
                              sorted(groups.items(), key=lambda kv: -len(kv[1]))],
            "wall_s": round(wall_s, 2),
            "samples": samples, "worst": worst}


def _missed(s: dict) -> list[str]:
    """The criteria a failed run missed; a run that never got to its criteria (bad input, a
    fault) misses its outcome."""
    missed = s.get("missed")
    if missed is None:
        missed = [c["name"] for c in s["criteria"] if not c["passed"]]
    return missed or [s["outcome"]]


def _quantiles(x: list[float]) -> dict[str, float] | None:
    """min / median / max of the fall times, s (None if nothing fell)."""
    if not x:
        return None
    return {"min": min(x), "median": float(np.median(x)), "max": max(x)}


def _fall(rep: dict) -> str:
    """" (|θ − θo| > 90°)": the rig's fall threshold in words, "" if it has none."""
    fall = rep.get("fall_deg")
    return f" (|θ − θo| > {fall:g}°)" if fall is not None else ""


def _print_summary(rep: dict) -> None:
    w = sys.stderr.write
    w(f"{rep['scenario']}: {rep['passed']}/{rep['runs']} passed ({rep['failed']} failed, "
      f"{rep['faults']} faulted), ±{rep['spread'] * 100:g} % on {', '.join(rep['params'])}, "
      f"seed {rep['seed']}, controller told the {rep['design']} parameters, "
      f"{rep['wall_s']:.1f} s wall\n")
    if rep["fell"]:
        q = rep["fell_before_s"]
        w(f"  fell{_fall(rep)} in {rep['fell']} runs, at t = {q['min']:.2f} s "
          f"(earliest), {q['median']:.2f} s (median), {q['max']:.2f} s (latest)\n")
    if rep.get("linear_unstable"):
        w(f"  linear loop unstable on {rep['linear_unstable']} of these legs (growth > 0 before "
          f"any disturbance; {rep['linear_unstable_fell']} of them fell)\n")
    for name, n in sorted(rep["failures_by_criterion"].items(), key=lambda kv: -kv[1]):
        w(f"  {name}: failed in {n} runs\n")
    if rep["missed_groups"]:
        w("  failed runs by what they missed:\n")
    for g in rep["missed_groups"]:
        runs = g["runs"]
        shown = ", ".join(map(str, runs[:12])) + (f", … ({len(runs) - 12} more)"
                                                  if len(runs) > 12 else "")
        w(f"    {len(runs)} missed {' + '.join(g['missed'])}: runs {shown}\n")
    s = rep["worst"]
    if s is not None:
        rel = ", ".join(f"{k} {100 * (v / rep['nominal'][k] - 1):+.1f} %"
                        for k, v in s["params"].items())
        w(f"  worst: run {s['index']} ({s['outcome']}): {rel}; {_deviation(s, rep)}\n")
        if s.get("fault"):
            from .cli_run import fault_text

            w(f"    fault: {fault_text(s['fault'])}\n")
        for c in s["criteria"]:
            if not c["passed"]:
                w(f"    [FAIL] {c['name']}: {_criterion_text(c, s.get('fell_at_s'), rep.get('fall_deg'))}\n")


def _deviation(s: dict, rep: dict) -> str:
    """The worst run's deviation in words: "fell at t = ... s" once the robot has fallen (an
    angle past the rig's fall_deg: the deviation then only says how far the unconstrained FMU
    swung)."""
    if s.get("fell_at_s") is not None:
        return f"fell at t = {s['fell_at_s']:.2f} s{_fall(rep)}"
    if not s["max_dev_deg"]:
        return "no deviation measured (the run logged no angle)"
    return "max deviation " + ", ".join(
        f"{k} {v:.3g}°" if v is not None else f"{k} not finite"
        for k, v in s["max_dev_deg"].items())


def _criterion_text(c: dict, fell_at_s: float | None = None,
                    fall_deg: float | None = None) -> str:
    """A failed criterion in words: its own message, else its value against its limit; on a
    robot that fell, a message that measures an angle past ``fall_deg`` says that it fell
    instead (past the fall the angle is the unconstrained FMU's swing, not a deviation)."""
    msg = c.get("message")
    if msg and fell_at_s is not None and fall_deg is not None and any(
            float(x) > fall_deg for x in re.findall(r"(\d+(?:\.\d*)?)°", msg)):
        return f"the leg fell at t = {fell_at_s:.2f} s"
    if msg:
        return msg
    value = "not measured" if c.get("value") is None else f"{c['value']:.4g}"
    return value + ("" if c.get("limit") is None else f" (limit {c['limit']:.4g})")
