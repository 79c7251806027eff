"""Do the shipped HIL defaults work on this machine? Fault-injection runs with hil/leg.toml as is.

    .venv/bin/python bench/hil_defaults.py [--runs 3] [--fault amp@1.5] [--seconds 3]
                                           [--hil HIL.toml] [--scenario S]

Each run starts ``testbench emulate --pty --fault F`` and runs ``testbench run S --plant
serial:<pty> --hil HIL`` (default: the shipped hil/leg.toml, nothing raised), and prints how
it ended: the fault and when, against the injected time (a run that stopped before it never
tested the fault), the host profile the calibration picked, lateness p50/p99/max, overruns,
lost steps and the real-time criteria. On a loaded 2-core VM with the old defaults (strict
limits everywhere) 8 of 9 such runs stopped before the fault with "10 consecutive overruns"
(issue 18). Nothing is asserted: the figures are this machine's, at this load.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from hil_setup import CLI, ROOT, emulator


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--fault", default="amp@1.5")
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--hil", default=str(ROOT / "hil/leg.toml"))
    ap.add_argument("--scenario", default="scenarios/leg_settle.toml")
    args = ap.parse_args()
    at = float(args.fault.partition("@")[2].partition(":")[0] or 0)
    reached = 0
    for i in range(args.runs):
        load = os.getloadavg()[0]
        out = Path(f"/tmp/hil_defaults_{os.getpid()}_{i}.mcap")
        with emulator(args.scenario, [args.fault], pin=False) as emu:
            r = subprocess.run([*CLI, "run", args.scenario, "--plant", f"serial:{emu.port}",
                                "--hil", args.hil, "--set", f"run.stop_time={args.seconds:g}",
                                "--json", "--quiet", "--out", str(out)],
                               cwd=ROOT, capture_output=True, text=True)
        out.unlink(missing_ok=True)
        try:
            rep = json.loads(r.stdout)
        except ValueError:
            print(f"run {i}: no JSON (exit {r.returncode}): {r.stderr[-300:]}")
            continue
        rt = rep.get("realtime") or {}
        f = rep.get("fault") or {}
        t = f.get("t")
        ok = t is not None and t >= at - 0.002
        reached += ok
        lat = rt.get("lateness_us") or {}
        crit = " ".join(f"{c['name']}={'pass' if c['passed'] else 'FAIL'}"
                        for c in rep.get("criteria", []) if c["name"].startswith("max_"))
        print(f"run {i} (load {load:.1f}): exit {rep['exit_code']} {rep['outcome']}"
              + (f", {f['kind']} at {t:.3f} s ({'after' if ok else 'BEFORE'} the fault "
                 f"at {at:g} s)" if f else "")
              + f"; profile {rt.get('profile')}; lateness p50 {lat.get('p50')} p99 "
              f"{lat.get('p99')} max {lat.get('max')} µs; overruns {rt.get('overruns')}, lost "
              f"steps {rt.get('lost_steps')} of {rep.get('steps')}; {crit}", flush=True)
    print(f"{reached} of {args.runs} runs reached the injected fault ({args.fault})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
