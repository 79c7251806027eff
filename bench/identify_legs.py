"""Validation of ``testbench identify leg`` on simulated legs it was not designed for.

    python bench/identify_legs.py [--runs 20] [--seed 1515] [--spread 0.05] [--workers 2]
                                  [--scenario scenarios/leg_identify.toml] [--json]

Draws ``--runs`` legs from the ±spread box on L1, Lc1x, Lc1y, Lc2, M1, M2, I1, I2, Im with the
Monte Carlo sampler (testbench.montecarlo.plan; seeds other than the Monte Carlo's 0), runs
scenarios/leg_identify.toml on each (the nominal LQR holds the leg, a PRBS on the knee), logs
it to MCAP, identifies the leg from the log and compares each identified combination with
the truth at the log's θ2* (rigs.leg.identify.combos). A combination passes when it is within
1 % of the truth or within 3 standard errors, when that is wider (issue 15 §3). Prints per
combination the median and largest |error| in % and in standard errors, and the pass count.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.chdir(ROOT)


def one(job) -> dict:
    from rigs.leg.identify import identify
    from rigs.leg.identify_log import load_leg_log
    from testbench.errors import InputError
    from testbench.montecarlo import run_one

    res = run_one(job)
    out = {"index": job.index, "params": job.params, "run_outcome": res["outcome"],
           "max_dev_deg": res.get("max_dev_deg")}
    try:
        t0 = time.perf_counter()
        ident = identify(load_leg_log(job.out))
        out["identify_s"] = time.perf_counter() - t0
    except InputError as e:
        return {**out, "error": str(e)}
    truth = ident.truth(job.params)
    out["combos"] = {k: {"value": v, "std": ident.std[k], "truth": truth[k],
                         "err_pct": 100 * (v / truth[k] - 1),
                         "z": (v - truth[k]) / ident.std[k]} for k, v in ident.values.items()}
    out["ok"] = all(abs(c["err_pct"]) <= 1.0 or abs(c["z"]) <= 3.0
                    for c in out["combos"].values())
    Path(job.out).unlink(missing_ok=True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1515)
    ap.add_argument("--spread", type=float, default=0.05)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scenario", default="scenarios/leg_identify.toml",
                    help="the experiment (default scenarios/leg_identify.toml)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    from testbench.montecarlo import plan

    with tempfile.TemporaryDirectory() as tmp:
        p = plan(a.scenario, a.runs, a.spread, seed=a.seed, out_dir=tmp)
        t0 = time.perf_counter()
        with ProcessPoolExecutor(a.workers) as ex:
            rows = list(ex.map(one, p.jobs))
        wall = time.perf_counter() - t0
    good = [r for r in rows if "combos" in r]
    summary = {"runs": a.runs, "seed": a.seed, "spread": a.spread, "identified": len(good),
               "passed": sum(bool(r.get("ok")) for r in rows), "wall_s": wall,
               "errors": [r["error"] for r in rows if "error" in r], "combos": {}}
    for k in (good[0]["combos"] if good else {}):
        e = sorted(abs(r["combos"][k]["err_pct"]) for r in good)
        z = sorted(abs(r["combos"][k]["z"]) for r in good)
        rel = sorted(100 * r["combos"][k]["std"] / abs(r["combos"][k]["value"]) for r in good)
        summary["combos"][k] = {"median_abs_err_pct": e[len(e) // 2], "max_abs_err_pct": e[-1],
                                "median_abs_z": z[len(z) // 2], "max_abs_z": z[-1],
                                "median_rel_std_pct": rel[len(rel) // 2]}
    if a.json:
        print(json.dumps({"summary": summary, "rows": rows}, indent=2))
        return 0
    print(f"{summary['passed']}/{a.runs} legs: every combination within 1 % or 3 std "
          f"(seed {a.seed}, ±{100 * a.spread:g} %, {wall:.0f} s wall)")
    print(f"{'combination':14s} {'|err| med':>10s} {'|err| max':>10s} {'|z| med':>8s} "
          f"{'|z| max':>8s} {'std med':>8s}")
    for k, s in summary["combos"].items():
        print(f"{k:14s} {s['median_abs_err_pct']:9.3f}% {s['max_abs_err_pct']:9.3f}% "
              f"{s['median_abs_z']:8.2f} {s['max_abs_z']:8.2f} {s['median_rel_std_pct']:7.3f}%")
    for r in rows:
        if not r.get("ok"):
            errs = {k: round(c["err_pct"], 3) for k, c in r.get("combos", {}).items()}
            print(f"leg {r['index']}: {r.get('error') or errs}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
