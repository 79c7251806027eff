"""Biped Poincaré benchmarks, printed from one run (not a test):

1. wall time of a 100-point sweep of scenarios/biped_poincare.toml on ``--workers`` processes
   (default 2; issue 17 asks < 10 s) and, with ``--serial``, on one (same fixed points);
2. the fixed point, its slope and the lower end of λ's domain (bisection, 1e-3 rad/s) with the
   controller (and plant step) at 1, 5 and 10 kHz.

    .venv/bin/python bench/biped_poincare.py [--workers 2] [--serial]
"""

from __future__ import annotations

import argparse
import os
import time

from rigs.biped.poincare import load_setup, one_step, sweep

SCENARIO = "scenarios/biped_poincare.toml"


def lower_edge(s, lo=1.2, hi=1.5, tol=1e-3):
    """Smallest ω with λ defined, by bisection (assumes one edge in [lo, hi])."""
    while hi - lo > tol:
        mid = (lo + hi) / 2
        if one_step(s, mid).lam is None:
            lo = mid
        else:
            hi = mid
    return hi


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--serial", action="store_true", help="also the sweep on one process")
    a = ap.parse_args()
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    s = load_setup(SCENARIO, [], {"points": 100})
    t0 = time.perf_counter()
    res = sweep(s, workers=a.workers)
    wall = time.perf_counter() - t0
    fp = [(f["omega"], f["slope"]) for f in res["fixed_points"]]
    print(f"100-point sweep (with fixed-point refinement), {a.workers} workers: {wall:.1f} s; "
          f"fixed points {fp}")
    if a.serial:
        t0 = time.perf_counter()
        one = sweep(s, workers=1)
        w1 = time.perf_counter() - t0
        same = [(f["omega"], f["slope"]) for f in one["fixed_points"]] == fp
        print(f"  1 worker: {w1:.1f} s (speed-up {w1 / wall:.2f}); same fixed points: {same}")
    fps = {}
    for hz in (1000, 5000, 10000):
        sh = load_setup(SCENARIO, [f"run.step={1 / hz!r}", f"controller.rate_hz={float(hz)!r}"],
                        {"points": 25})
        r = sweep(sh, workers=a.workers)
        edge = lower_edge(sh)
        fp = r["fixed_points"]
        fps[hz] = fp[0]["omega"] if fp else float("nan")
        print(f"{hz:>6} Hz: fixed points {[(round(f['omega'], 5), round(f['slope'], 4)) for f in fp]}, "
              f"lambda defined from {edge:.3f} rad/s, domain {r['domain']}")
    for hz in (1000, 5000):
        print(f"fixed point {hz} Hz - 10 kHz: {fps[hz] - fps[10000]:+.5f} rad/s")
    del res


if __name__ == "__main__":
    main()
