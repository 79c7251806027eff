"""How long `testbench identify leg` takes on a 60 s log at 1 kHz (goal: under 10 s).

    python bench/identify_speed.py [LOG.mcap] [--repeat 3]

Without LOG, runs scenarios/leg_identify.toml once to make one (runs/leg_identify.mcap).
Prints, best of ``--repeat``: reading the log (rigs/leg/identify_log.py), the fit
(rigs/leg/identify.py), both in-process (wall and CPU), and the whole command in a fresh
process (`testbench identify leg LOG --json`, imports included).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _best(fn, repeat: int):
    walls, cpus, out = [], [], None
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return min(walls), min(cpus), out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("log", nargs="?")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    log = a.log
    if log is None:
        log = str(ROOT / "runs" / "leg_identify.mcap")
        subprocess.run([sys.executable, "-m", "testbench.cli", "run",
                        "scenarios/leg_identify.toml", "--out", log, "-q"], cwd=ROOT, check=False)
    from rigs.leg.identify import identify
    from rigs.leg.identify_log import load_leg_log

    identify(load_leg_log(log))  # warm: imports (scipy.signal), page cache
    rw, rc, rec = _best(lambda: load_leg_log(log), a.repeat)
    fw, fc, _ = _best(lambda: identify(rec), a.repeat)
    cmd = [sys.executable, "-m", "testbench.cli", "identify", "leg", log, "--json"]
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    cw, _, _ = _best(lambda: subprocess.run(cmd, cwd=ROOT, capture_output=True, check=True),
                     a.repeat)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    ccpu = (after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime) / a.repeat
    n = len(rec.t)
    print(f"{log}: {n} steps, {rec.t[-1] - rec.t[0]:.1f} s of log")
    print(f"  read log        {rw:6.2f} s wall  {rc:6.2f} s CPU")
    print(f"  fit             {fw:6.2f} s wall  {fc:6.2f} s CPU")
    print(f"  whole command   {cw:6.2f} s wall  {ccpu:6.2f} s CPU (fresh process: imports, "
          "read, fit, print; CPU: mean)")
    print(f"  goal < 10 s: wall {'met' if cw < 10 else 'NOT met'}, CPU "
          f"{'met' if ccpu < 10 else 'NOT met'} (wall: best of {a.repeat})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
