"""What a hard kill (SIGKILL) loses of the leg's MCAP log, with and without the writer thread.

    .venv/bin/python bench/mcap_kill.py [--kills N]

Each kill: a child process runs scenarios/leg_disturbance.toml (600 s of it, so the kill comes
mid-run) on the compiled path with the MCAP logger (``thread=True``, the default, or
``thread=False``) and, before it, an observer that stores the number of steps handed to the
observers in a shared 8-byte file; the parent sends SIGKILL at a random moment 0.5-2.5 s into
the run, then reads what survived (testbench.log.logread, which reads a torn file up to its
tear). Lost = steps handed over - steps in the file, in ms of simulated time (h = 1 ms). The
bound: the writer's open chunk (32 KiB, ~150 steps of the leg, or 250 ms) and the block being
handed over (256 steps), plus, with the thread, the block being written
(mcap_thread.IN_FLIGHT, 256 steps).
"""

from __future__ import annotations

import argparse
import mmap
import os
import random
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from testbench.log.logread import read_log  # noqa: E402

CHILD = textwrap.dedent("""
    import mmap, struct, sys
    sys.path.insert(0, {root!r})
    from rigs.leg.assemble import assemble
    from testbench.log.mcap_log import McapLogger
    from testbench.runner import run
    from testbench.scenario import load_scenario
    f = open({progress!r}, "r+b")
    mem = mmap.mmap(f.fileno(), 8)

    class Progress:
        def on_start(self, system, info, bus): pass
        def on_step(self, k, t_ns, bus): mem[:8] = struct.pack("<q", k + 1)
        def on_block(self, k0, t_ns, rows): mem[:8] = struct.pack("<q", k0 + len(t_ns))
        def on_event(self, event): pass
        def on_stop(self, summary): pass

    sc = load_scenario({scenario!r}, ["run.engine=native", "run.stop_time=600"])
    asm = assemble(sc)
    open({ready!r}, "w").close()
    run(asm.algorithm, sc.run.n_steps, asm.info,
        [Progress(), McapLogger({log!r}, thread={thread})], asm.externals, asm.edges)
""")


def one_kill(d: Path, thread: bool, delay: float) -> tuple[int, int]:
    """(steps handed to the logger, steps in the killed file)."""
    progress, log, ready = d / "progress", d / "k.mcap", d / "ready"
    for p in (log, ready):
        p.unlink(missing_ok=True)
    progress.write_bytes(bytes(8))
    code = CHILD.format(root=str(ROOT), progress=str(progress), log=str(log), ready=str(ready),
                        scenario=str(ROOT / "scenarios" / "leg_disturbance.toml"),
                        thread=thread)
    p = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT)
    try:
        while not ready.exists():
            assert p.poll() is None, "the child ended before its run"
            time.sleep(0.01)
        time.sleep(delay)
        os.kill(p.pid, signal.SIGKILL)
    finally:
        p.wait()
    with open(progress, "rb") as f:
        handed = int.from_bytes(mmap.mmap(f.fileno(), 8, access=mmap.ACCESS_READ)[:8], "little")
    data = read_log(log)
    logged = len(data.channels["plant"].t_ns) - 1 if "plant" in data.channels else 0
    return handed, logged


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--kills", type=int, default=6)
    a = ap.parse_args()
    rng = random.Random(0)
    lost: dict[bool, list[int]] = {True: [], False: []}
    with tempfile.TemporaryDirectory() as d:
        for _ in range(a.kills):
            delay = rng.uniform(0.5, 2.5)
            for thread in (True, False):
                handed, logged = one_kill(Path(d), thread, delay)
                lost[thread].append(handed - logged)
    print(f"{time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC, {a.kills} kills each, load "
          f"average {os.getloadavg()[0]:.1f}")
    for thread, xs in lost.items():
        xs = sorted(xs)
        print(f"thread={thread!s:5s} lost ms of simulated time: max {xs[-1]}, median "
              f"{xs[len(xs) // 2]}, all {xs}")


if __name__ == "__main__":
    main()
