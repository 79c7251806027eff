"""What MCAP logging costs the leg closed loop, per-message path against bulk, in one run.

    .venv/bin/python bench/mcap_leg.py [--seconds S] [--repeat R]

Runs ``scenarios/leg_disturbance.toml`` (encoder + LQR + filter + Leg.fmu, h = 1 ms) cut to S
simulated seconds, R times each way, interleaved: no log, ``McapLogger(bulk=False)`` (the
encoder the logger had before the bulk path: one ``%.17g`` template per step) and
``McapLogger()`` (the bulk path). Prints the best and median µs/step of the stepping loop
(from the observers' on_start to on_stop, so the log's finish is in, the criteria are not)
and the logging cost as the difference to the run without a log. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from peers import Stopwatch, clock  # noqa: E402

from rigs.leg.assemble import assemble  # noqa: E402
from testbench.log.mcap_log import McapLogger  # noqa: E402
from testbench.runner import run  # noqa: E402
from testbench.scenario import load_scenario  # noqa: E402


def once(seconds: float, mode: str) -> float:
    sc = load_scenario(ROOT / "scenarios" / "leg_disturbance.toml",
                       [f"run.stop_time={seconds}"])
    asm = assemble(sc)
    watch = Stopwatch()
    obs: list = []
    tmp = None
    if mode != "none":
        tmp = tempfile.NamedTemporaryFile(suffix=".mcap", delete=False)
        obs.append(McapLogger(tmp.name, bulk=mode == "bulk"))
    res = run(asm.algorithm, sc.run.n_steps, asm.info, [*obs, watch], asm.externals, asm.edges)
    if tmp is not None:
        os.unlink(tmp.name)
    return (watch.t1 - watch.t0) / res.steps * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    logging.disable(logging.WARNING)
    modes = ("none", "per-message", "bulk")
    got: dict[str, list[float]] = {m: [] for m in modes}
    print(f"leg_disturbance cut to {args.seconds:g} s at 1 kHz, {args.repeat} interleaved runs "
          f"each; load average {os.getloadavg()[0]:.1f} "
          f"({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})")
    for _ in range(args.repeat):
        for m in modes:
            got[m].append(once(args.seconds, m))
    base = min(got["none"])
    for m in modes:
        best, med = min(got[m]), float(np.median(got[m]))
        extra = "" if m == "none" else f"   logging {best - base:6.2f} us/step (best - best)"
        print(f"  {m:12} {best:7.2f} us/step best, {med:7.2f} median{extra}")
    pm, bk = min(got["per-message"]) - base, min(got["bulk"]) - base
    if bk > 0:
        print(f"  logging cost, per-message / bulk: {pm / bk:.2f}")


if __name__ == "__main__":
    main()
