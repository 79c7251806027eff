"""Biped Poincaré benchmarks, printed from one run (not a test):

1. wall time of a 100-point sweep of scenarios/biped_poincare.toml (the issue asks < 1 min);
2. the fixed point, its slope and the lower end of λ's domain (bisection, 1e-3 rad/s) with the
   controller (and plant step) at 1, 5 and 10 kHz.

    .venv/bin/python bench/biped_poincare.py
"""

from __future__ import annotations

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
    s = load_setup(SCENARIO, [], {"points": 100})
    t0 = time.perf_counter()
    res = sweep(s)
    wall = time.perf_counter() - t0
    print(f"100-point sweep (with fixed-point refinement): {wall:.1f} s")
    fps = {}
    for hz in (1000, 5000, 10000):
        sh = load_setup(SCENARIO, [f"run.step={1 / hz!r}", f"controller.rate_hz={float(hz)!r}"],
                        {"points": 25})
        r = sweep(sh)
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
