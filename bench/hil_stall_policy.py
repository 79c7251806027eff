"""Overrun policy benchmark: injected board stalls at rest, ``skip`` against ``burst``.

    .venv/bin/python bench/hil_stall_policy.py [--stalls 10] [--stall-ms 50] [--every 3]
                                               [--policies skip,burst] [--no-pin]

For each policy (hil/leg.toml ``realtime.overrun_policy``) it runs the LQR of
scenarios/leg_disturbance.toml at rest (the scenario without its disturbances, the leg
starting at its equilibrium) against ``testbench emulate --pty --fault stall@T:D``, one stall
every ``--every`` s from 5 s on, and reports for each stall the largest deviation of θ1 or θ2
from the equilibrium (degrees, from the HIL log) in the ``--every`` s after it, against the
scenario's 0.1° recovery band, and how many commands reached the board in the 20 ms after the
stall (the emulator's ``stall_over`` line: a burst shows here). The quiet stretch before the
first stall gives the leg's wander at rest, for scale.

The HIL file is a copy of hil/leg.toml with the overrun limit and watchdogs raised (host
300 ms, board 400 ms: a 50 ms stall is measured instead of ending the run), pinned as
bench/hil_realtime.py pins (the emulator to CPU 0, the run loop to the last one). The VM's own
stalls (5-75 ms now and then) come on top, in both runs: the lost-step counts say how many.
Nothing here is asserted; one run per policy is one sample.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from hil_setup import CLI, ROOT, bench_hil_toml, emulator

sys.path.insert(0, str(ROOT))  # this checkout's testbench, not an installed one

from testbench.log.logread import read_log  # noqa: E402

SCENARIO = ROOT / "scenarios/leg_disturbance.toml"
BAND_DEG = 0.1  # the scenario's recovery band


def at_rest(tmp: Path) -> Path:
    """leg_disturbance.toml up to its first disturbance, with only the no-fault criterion."""
    text = SCENARIO.read_text()
    path = tmp / "leg_at_rest.toml"
    path.write_text(text[:text.index("[[disturbance]]")] + '[[criteria]]\nkind = "no_fault"\n')
    return path


def run_policy(policy: str, scenario: Path, times: list[float], stall_s: float, stop_s: float,
               tmp: Path, pin: bool) -> dict:
    faults = [f"stall@{t:g}:{stall_s:g}" for t in times]
    log = tmp / f"{policy}.mcap"
    toml = bench_hil_toml(tmp / f"leg_{policy}.toml", pin, policy)
    with emulator(scenario, faults, pin) as emu:
        r = subprocess.run([*CLI, "run", str(scenario), "--plant", f"serial:{emu.port}",
                            "--hil", str(toml), "--set", f"run.stop_time={stop_s:g}",
                            "--json", "--quiet", "--out", str(log)],
                           cwd=ROOT, capture_output=True, text=True)
    rep = json.loads(r.stdout)
    events = emu.events
    data = read_log(log)
    run = data.metadata["run"]
    t = data.channels["plant"].t_ns * 1e-9
    dev = np.degrees(np.maximum(np.abs(data["plant.theta1"] - float(run["equilibrium.theta1o"])),
                                np.abs(data["plant.theta2"] - float(run["equilibrium.theta2o"]))))
    every = times[1] - times[0] if len(times) > 1 else stop_s - times[0]
    after = [e for e in events if e["event"] == "stall_over"]
    per = []
    for i, t0 in enumerate(times):
        w = (t >= t0) & (t < t0 + every)
        per.append({"at_s": t0, "max_deg": float(dev[w].max()),
                    "commands_20ms": len(after[i]["commands_ms"]) if i < len(after) else None})
    quiet = (t >= 0.5) & (t < times[0])
    return {"policy": policy, "report": rep, "stalls": per,
            "rest_max_deg": float(dev[quiet].max()) if quiet.any() else math.nan}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stalls", type=int, default=10)
    ap.add_argument("--stall-ms", type=float, default=50.0)
    ap.add_argument("--every", type=float, default=3.0, help="s between stalls")
    ap.add_argument("--policies", default="skip,burst")
    ap.add_argument("--no-pin", action="store_true")
    args = ap.parse_args()
    times = [5.0 + i * args.every for i in range(args.stalls)]
    stop_s = times[-1] + args.every
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        scenario = at_rest(tmp)
        for policy in args.policies.split(","):
            res = run_policy(policy, scenario, times, args.stall_ms * 1e-3, stop_s, tmp,
                             not args.no_pin)
            rep, rt = res["report"], res["report"]["realtime"] or {}
            out = [s for s in res["stalls"] if s["max_deg"] > BAND_DEG]
            print(f"{policy}: {len(out)} of {len(times)} stalls of {args.stall_ms:g} ms left the "
                  f"±{BAND_DEG:g}° band ({rep['outcome']}, {rep['steps']} steps; lost steps "
                  f"{rt.get('lost_steps')}, skipped {rt.get('skipped_steps')}, overruns "
                  f"{rt.get('overruns')}); wander at rest before the first "
                  f"{res['rest_max_deg']:.3f}°")
            for s in res["stalls"]:
                print(f"  stall at {s['at_s']:5.1f} s: max deviation {s['max_deg']:.3f}° in the "
                      f"{args.every:g} s after it; {s['commands_20ms']} commands in the 20 ms "
                      "after it")
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
