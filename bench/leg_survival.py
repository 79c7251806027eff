"""Survival table of the leg controllers: the longest 0.5 N·m pulse and the largest initial
offsets each one survives, found by bisection on runs of the real master and Leg.fmu.

    python bench/leg_survival.py [--controllers lqr,mu] [--workers W] [--set K=V]... [--json]

Controllers: ``lqr`` = scenarios/leg_disturbance.toml, ``mu`` = scenarios/leg_mu_disturbance.toml
(whatever design controllers/designs/leg_mu.json holds; ``--set controller.file=...`` with
``--controllers mu`` tries another). Every run is that scenario shortened by ``--set``:
``run.stop_time = 20`` s; the scenario's largest pulse on d1 becomes a single clockwise
0.5 N·m pulse from t = 2 s (duration bisected to 0.01 s in (0, 10] s, so it ends with at least
8 s, the scenario's recovery limit, to go); the others are moved past the end. For the offsets
there is no pulse and ``initial.theta1_deg`` (or ``theta2_deg``) is bisected to 0.1°, each
sign separately, up to 30° (θ1) or 60° (θ2).

Two bounds per cell, each bisected on its own:
  recovers  the run does not fault, both angles stay within 90° of the equilibrium (a fall of
            this ground-less leg goes past that), and both are inside the scenario's 0.1° band
            of the equilibrium over the last second (t = 19..20 s);
  stays up  the run does not fault and both angles stay within 90° (no fall), however slowly
            they return: near the recovery bound a slow return can still be just outside the
            band at 20 s, which is not a fall.
Bisection assumes the outcome is monotone in the size; it reports the largest size seen to
pass and the smallest seen to fail (the "recovers" bound of μ in θ2 is not monotone at the
0.1° level: a slow tail ending near 0.1°). Runs go through
testbench.montecarlo.run_one (the scenario machinery, no MCAP log); the bisections run in
parallel, one per process.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rigs.leg import RIG  # noqa: E402
from testbench.montecarlo import Job, run_one  # noqa: E402
from testbench.sweep import run_all  # noqa: E402
from testbench.scenario import load_scenario  # noqa: E402

FALL_DEG = RIG.montecarlo.fall_deg  # the Monte Carlo's fall: 90° off the equilibrium

SCENARIOS = {"lqr": "scenarios/leg_disturbance.toml", "mu": "scenarios/leg_mu_disturbance.toml"}
STOP_S, PULSE_AT_S, AMPLITUDE = 20.0, 2.0, -0.5
BAND_DEG = 0.1
FAR = 1000.0  # s, a start past run.stop_time: the disturbance never acts and has no criterion


@dataclass(frozen=True)
class Search:
    controller: str
    scenario: str
    kind: str  # "pulse_s", "theta1_deg", "theta2_deg"
    test: str  # "recovers" or "stays_up"
    sign: float  # +1 / -1 (offsets), +1 (pulse)
    cap: float
    tol: float
    sets: tuple[str, ...]


def base_sets(scenario: str, user: list[str], pulse: bool) -> tuple[list[str], int | None]:
    """The --set list that leaves one pulse (index returned) or none."""
    sc = load_scenario(scenario, user)
    d1 = [i for i, d in enumerate(sc.disturbances) if d.input == "d1" and d.shape == "pulse"]
    keep = max(d1, key=lambda i: abs(sc.disturbances[i].amplitude)) if pulse and d1 else None
    sets = [*user, f"run.stop_time={STOP_S}"]
    for i in range(len(sc.disturbances)):
        if i == keep:
            sets += [f"disturbance[{i}].start={PULSE_AT_S}", f"disturbance[{i}].amplitude={AMPLITUDE}"]
        else:
            sets.append(f"disturbance[{i}].start={FAR}")
    return sets, keep


def survives(r: dict, test: str = "recovers") -> bool:
    if r["outcome"] in ("fault", "link_lost", "bad_input", "interrupted"):
        return False
    md, fd = r["max_dev_deg"].values(), r["final_dev_deg"].values()
    up = bool(md) and all(v is not None and v < FALL_DEG for v in md)
    return up and (test == "stays_up" or all(v is not None and v <= BAND_DEG for v in fd))


def trial(s: Search, size: float, keep: int | None) -> dict:
    if s.kind == "pulse_s":
        extra = [f"disturbance[{keep}].duration={size!r}"]
    else:
        extra = [f"initial.{s.kind}={s.sign * size!r}"]
    return run_one(Job(0, s.scenario, tuple(s.sets) + tuple(extra), {s.kind: s.sign * size}))


def bisect(s: Search) -> dict:
    """Largest size in (0, cap] that survives, to ``tol``."""
    keep = None
    if s.kind == "pulse_s":
        _, keep = base_sets(s.scenario, [], True)
    t0 = time.perf_counter()
    runs = 0
    lo, hi = 0.0, s.cap
    r = trial(s, hi, keep)
    runs += 1
    if survives(r, s.test):
        lo, hi = s.cap, None
    else:
        while hi - lo > s.tol:
            mid = round(round((lo + hi) / 2 / s.tol) * s.tol, 6)
            if mid <= lo or mid >= hi:
                break
            ok = survives(trial(s, mid, keep), s.test)
            runs += 1
            lo, hi = (mid, hi) if ok else (lo, mid)
    return {"controller": s.controller, "kind": s.kind, "sign": s.sign, "test": s.test,
            "survives": lo,
            "fails": hi, "capped": hi is None, "cap": s.cap, "runs": runs,
            "wall_s": round(time.perf_counter() - t0, 1)}


def searches(controllers: list[str], user: list[str]) -> list[Search]:
    out = []
    for c in controllers:
        scn = SCENARIOS[c]
        pulse_sets, _ = base_sets(scn, user, True)
        rest_sets, _ = base_sets(scn, user, False)
        for test in ("recovers", "stays_up"):
            out.append(Search(c, scn, "pulse_s", test, 1.0, 10.0, 0.01, tuple(pulse_sets)))
            for kind, cap in (("theta1_deg", 30.0), ("theta2_deg", 60.0)):
                for sign in (1.0, -1.0):
                    out.append(Search(c, scn, kind, test, sign, cap, 0.1, tuple(rest_sets)))
    return out


def table(results: list[dict]) -> str:
    def cell(r: dict, unit: str) -> str:
        if r["capped"]:
            return f">= {r['survives']:g} {unit} (cap)"
        return f"{r['survives']:.2f} {unit}" if unit == "s" else f"{r['survives']:.1f}{unit}"

    rows = ["| controller | bound | 0.5 N·m pulse | θ1 offset + | θ1 offset − | θ2 offset + "
            "| θ2 offset − |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for c in dict.fromkeys(r["controller"] for r in results):
        for test in ("recovers", "stays_up"):
            mine = {(r["kind"], r["sign"]): r for r in results
                    if r["controller"] == c and r["test"] == test}
            cells = [cell(mine[("pulse_s", 1.0)], "s")]
            for kind in ("theta1_deg", "theta2_deg"):
                for sign in (1.0, -1.0):
                    cells.append(cell(mine[(kind, sign)], "°"))
            rows.append(f"| {c} ({SCENARIOS[c]}) | {test.replace('_', ' ')} | "
                        + " | ".join(cells) + " |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--controllers", default="lqr,mu", help="comma-separated: lqr, mu")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--set", action="append", metavar="KEY=VALUE", default=[],
                   help="extra scenario override for every run (repeatable)")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    ctl = [c.strip() for c in a.controllers.split(",")]
    bad = [c for c in ctl if c not in SCENARIOS]
    if bad:
        p.error(f"--controllers: expected names from {sorted(SCENARIOS)}, got {bad}")
    t0 = time.perf_counter()
    results = run_all(bisect, searches(ctl, a.set), a.workers)
    wall = time.perf_counter() - t0
    if a.json:
        print(json.dumps({"results": results, "wall_s": round(wall, 1), "sets": a.set}))
    else:
        print(table(results))
        print(f"\n{sum(r['runs'] for r in results)} runs of {STOP_S:g} s in {wall:.0f} s wall "
              f"({a.workers} workers). Pulse: {AMPLITUDE} N·m on d1 from t = {PULSE_AT_S:g} s; "
              f"recovers = no fault, |θ − θo| < {FALL_DEG:g}°, within {BAND_DEG:g}° over the "
              f"last second of the run; stays up = no fault, |θ − θo| < {FALL_DEG:g}°.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
