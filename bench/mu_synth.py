"""Wall time of `testbench synth leg-mu` (issue 17: under 60 s here), and where it goes.

    python bench/mu_synth.py [--iterations N] [--points N] [--profile]

Runs the CLI once as a subprocess (defaults: the committed design's settings), prints wall and
CPU time, the load average before and after, μ (full and reduced) and the time per D-K
iteration, and the ratio of the wall time to the 60 s goal. ``--profile`` runs the same
synthesis in this process under cProfile instead and prints the cumulative time of each phase
(H∞ steps, μ upper and lower bounds, D-scale fits, scaled plant, reduction) as a share of the
whole, all from one run. Prints, never asserts.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=None)
    ap.add_argument("--points", type=int, default=None)
    ap.add_argument("--profile", action="store_true", help="cProfile in process, by phase")
    a = ap.parse_args()
    if a.profile:
        return profile(a)
    cmd = [sys.executable, "-m", "testbench.cli", "synth", "leg-mu", "--json", "--quiet"]
    if a.iterations is not None:
        cmd += ["--iterations", str(a.iterations)]
    if a.points is not None:
        cmd += ["--points", str(a.points)]
    load0 = os.getloadavg()[0]
    t0 = time.monotonic()
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.monotonic() - t0
    cpu = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode not in (0, 1):
        sys.stderr.write(r.stderr)
        return r.returncode
    out = json.loads(r.stdout)
    n_it = len(out["iterations"]) - 1
    print(f"synth leg-mu: wall {wall:.1f} s, CPU {cpu.ru_utime + cpu.ru_stime:.1f} s, "
          f"load {load0:.2f} -> {os.getloadavg()[0]:.2f}")
    print(f"  D-K iterations {n_it}, mu {out['mu_peak']:.4f} (order {out['order']}), "
          f"reduced mu {out['mu_reduced']:.4f} (order {out['reduced_order']})")
    print(f"  wall / 60 s goal = {wall / 60:.2f}; per iteration {wall / max(n_it, 1):.1f} s")
    return 0


#: phase -> (file suffix, function name) whose cumulative time is the phase's
PHASES = {
    "H-inf steps (slycot SB10AD)": ("mu_dk.py", "hinf_step"),
    "frequency responses (batched solve)": ("mu_bounds.py", "freqresp"),
    "mu upper bound (BFGS on log d)": ("mu_bounds.py", "mu_upper"),
    "mu lower bound (power iteration)": ("mu_bounds.py", "mu_lower"),
    "D-scale fits": ("mu_dk.py", "_fit_all"),
    "scaled plant (D P D^-1)": ("mu_dk.py", "scaled_plant"),
    "reduction (incl. its mu analyses)": ("mu_reduce.py", "reduce"),
    "balanced truncation (AB09MD)": ("modelsimp.py", "balanced_reduction"),
    "closed loop + frequency response": ("mu_dk.py", "analyze_mu"),
}


def profile(a) -> int:
    import cProfile
    import math
    import pstats

    import numpy as np

    sys.path.insert(0, str(ROOT))
    from controllers import mu_synthesis as ms

    n_it = ms.DEFAULT_ITER if a.iterations is None else a.iterations
    omega = np.logspace(-3, 4, ms.DEFAULT_POINTS if a.points is None else a.points)
    load0 = os.getloadavg()[0]
    pr = cProfile.Profile()
    t0 = time.monotonic()
    pr.enable()
    res = ms.synthesize(math.pi / 2, ms.DESIGN_WEIGHTS, omega, n_it)
    pr.disable()
    wall = time.monotonic() - t0
    st = pstats.Stats(pr).stats
    total = max(v[3] for v in st.values())
    print(f"synth leg-mu under cProfile: wall {wall:.1f} s (profiled total {total:.1f} s), "
          f"load {load0:.2f} -> {os.getloadavg()[0]:.2f}; mu {res.analysis.peak:.9f}, reduced "
          f"{res.analysis_reduced.peak:.5f} ({res.K_reduced.nstates} states)")
    for label, (suffix, fn) in PHASES.items():
        cum = sum(v[3] for (f, _, name), v in st.items() if f.endswith(suffix) and name == fn)
        calls = sum(v[1] for (f, _, name), v in st.items() if f.endswith(suffix) and name == fn)
        print(f"  {label:<38} {cum:7.1f} s  {cum / total:6.1%}  ({calls} calls)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
