"""Real-time benchmark: a HIL run at 1 kHz against the emulator on this machine.

    .venv/bin/python bench/hil_realtime.py [--seconds 60] [--scenario S]

Starts ``testbench emulate --pty``, runs ``testbench run SCENARIO --plant serial:<pty>`` for
the given time with hil/leg.toml (overrun limit raised so the run reports instead of
stopping), and prints the run's ``realtime`` statistics (lateness p50/p99/max, overruns, lost
steps, compute time) and the emulator's service time. Targets (issue 5): p99 lateness under
200 µs, no lost step. Never asserted: the numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "testbench.cli"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--scenario", default="scenarios/leg_disturbance.toml")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        toml = Path(tmp) / "leg.toml"
        toml.write_text((ROOT / "hil/leg.toml").read_text()
                        .replace("overrun_limit = 10", "overrun_limit = 1000000000"))
        emu = subprocess.Popen([*CLI, "emulate", "--pty", "--scenario", args.scenario],
                               cwd=ROOT, stdout=subprocess.PIPE, text=True)
        port = emu.stdout.readline().split()[1]
        try:
            r = subprocess.run([*CLI, "run", args.scenario, "--plant", f"serial:{port}",
                                "--hil", str(toml), "--set", f"run.stop_time={args.seconds:g}",
                                "--json", "--quiet", "--out", str(Path(tmp) / "bench.mcap")],
                               cwd=ROOT, capture_output=True, text=True)
        finally:
            emu.send_signal(signal.SIGTERM)
            out, _ = emu.communicate(timeout=10)
    rep = json.loads(r.stdout)
    rt = rep["realtime"] or {}
    summary = [json.loads(x) for x in out.splitlines() if x.startswith("{")][-1]
    load = os.getloadavg()
    print(f"HIL run, {rep['steps']} steps at 1 kHz ({rep['outcome']}, exit {rep['exit_code']}), "
          f"load average {load[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"  lateness  p50 {rt['lateness_us']['p50']:8.1f} µs  p99 {rt['lateness_us']['p99']:8.1f}"
          f" µs  max {rt['lateness_us']['max']:8.1f} µs   (target p99 < 200 µs)")
    print(f"  compute   p50 {rt['compute_us']['p50']:8.1f} µs  p99 {rt['compute_us']['p99']:8.1f}"
          f" µs  max {rt['compute_us']['max']:8.1f} µs")
    print(f"  overruns {rt['overruns']}, lost steps {rt['lost_steps']} (target 0); "
          f"SCHED_FIFO {rt['sched_fifo']}, mlockall {rt['mlockall']}")
    sv = summary.get("service_us") or {}
    print(f"  emulator answer time p50 {sv.get('p50')} µs p99 {sv.get('p99')} µs "
          f"max {sv.get('max')} µs; {summary['bad_frames']} bad frames")
    return 0


if __name__ == "__main__":
    sys.exit(main())
