"""Wall time of the parametric μ design, `testbench synth leg-mu --robust` (issue 15: goal
under 5 minutes here), split into the D-K design and the judgement (corners, mixed bound).

    python bench/mu_robust.py [--box PCT] [--perf-scale S] [--iterations N] [--mixed-points N]

Runs the CLI once as a subprocess with the committed robust design's settings (read from
controllers/designs/leg_mu_robust.json unless given), prints wall and CPU time, the load
average before and after, the design's and the whole command's wall time, μ, and the ratio
of the design's wall time to the 300 s goal. Prints, never asserts.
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
GOAL_S = 300.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--box", type=float, default=None)
    ap.add_argument("--perf-scale", type=float, default=None)
    ap.add_argument("--iterations", type=int, default=None)
    ap.add_argument("--mixed-points", type=int, default=None)
    a = ap.parse_args()
    meta = json.loads((ROOT / "controllers/designs/leg_mu_robust.json").read_text())
    box = meta["box_pct"] if a.box is None else a.box
    perf = meta["perf_scale"] if a.perf_scale is None else a.perf_scale
    cmd = [sys.executable, "-m", "testbench.cli", "synth", "leg-mu", "--robust", "--json",
           "--quiet", "--box", str(box), "--perf-scale", str(perf)]
    if a.iterations is not None:
        cmd += ["--iterations", str(a.iterations)]
    if a.mixed_points is not None:
        cmd += ["--mixed-points", str(a.mixed_points)]
    load0 = os.getloadavg()[0]
    t0 = time.monotonic()
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    wall = time.monotonic() - t0
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode not in (0, 1):
        sys.stderr.write(r.stderr)
        return r.returncode
    out = json.loads(r.stdout)
    mixed = out.get("mixed") or {}
    print(f"command: {' '.join(cmd[1:])}")
    print(f"load average before {load0:.1f}, after {os.getloadavg()[0]:.1f}")
    print(f"wall {wall:.1f} s (design {out['wall_design_s']:.1f} s, judgement "
          f"{out['wall_s'] - out['wall_design_s']:.1f} s), CPU {ru.ru_utime + ru.ru_stime:.1f} s")
    print(f"design / goal {GOAL_S:.0f} s: {out['wall_design_s'] / GOAL_S:.2f}")
    print(f"μ upper (complex) {out['mu_upper_complex']:.4f}, mixed RP "
          f"{mixed.get('rp_mixed_peak', float('nan')):.4f}, RS {mixed.get('rs_mixed_peak', float('nan')):.4f}; "
          f"corners stable {out['corners']['stable']}/{out['corners']['vertices']}; "
          f"order {out['order']} -> {out['reduced_order']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
