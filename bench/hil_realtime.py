"""Real-time benchmark: a HIL run at 1 kHz against the emulator on this machine.

    .venv/bin/python bench/hil_realtime.py [--seconds 60] [--scenario S] [--keep LOG.mcap]
                                           [--no-pin]

Starts ``testbench emulate --pty --cpu 0``, runs ``testbench run SCENARIO --plant
serial:<pty>`` for the given time with a copy of hil/leg.toml whose overrun limit and
watchdogs are raised (so a stall is measured instead of ending the run) and whose run loop is
pinned to the last CPU (``realtime.cpu = -1``; ``--no-pin``: neither is pinned), and prints
the run's ``realtime`` statistics (lateness p50/p99/max, overruns, lost steps, compute time),
the plant link's round trip (command written to its reading decoded, from
``realtime.links.plant``), the emulator's answer time, the load average before and after and
the CPU time of both processes. From the log's /clock channel (``--keep`` keeps the log) it
also counts the stalls: runs of consecutive lost steps. One stall of D ms loses about D steps
(deadlines are absolute), so a few long ones can outweigh many short ones.

When the run fails a criterion it prints each one with the run's own message, and for a
failed recovery what failed it after the deadline (already outside then, or back inside in
time and out again later) and whether a stall overlapped that. The bench's 60 s run
judges the last pulse's recovery (ends 35.3 s, deadline 43.3 s) up to 60 s, the 0.2 N·m one
from 26 to 29 s: a stall of tens of ms in those ~20 s can push the leg, which wanders up to
~0.06-0.08° at rest, out of the 0.1° band for ~1 s, and the run ends "criteria_failed". The
criteria are the scenario's, not loosened here: a failed one says what it measured.

First it measures the floor under the same load: two bare SCHED_FIFO processes (when
permitted) echoing a 13-byte command with a 27-byte reading at 1 kHz, over a pty and over a
socketpair. A pty hands every write to a kernel worker thread (the tty flip buffer's
workqueue, an ordinary SCHED_OTHER task), so on a loaded machine its p99 is the worker
waiting for a CPU; the socketpair shows the same two processes without that worker, and its
max the stalls no process escapes here (load, the hypervisor's steal time, printed last).
Targets (issue 5): p99 lateness under 200 µs, no lost step. Never asserted: the numbers
depend on the machine and on what else runs on it.

Where the lost steps came from here (a 2-vCPU VM, HZ=250; per-step traces, perf sched, and
C SCHED_FIFO 99 "witness" threads sleeping 1 ms on each CPU): stalls of the whole vCPU, which
the witnesses see too (a witness alone loses 26-66 steps per 30 s per CPU; the long stalls,
5-75 ms, start on a 100 ms grid: the host's, not ours); and round trips held up by the pty's
kernel worker queued behind other CPU-bound work until its CPU reschedules (see
hil/component.py WAIT_SLICE_S; the pinning here halves those). Not from the log writer (its
quiet-window wait: p99 11 µs, max 0.3 ms), chunk flushes (lost steps fall anywhere between
them), garbage collection (off) or the step's own compute.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import select
import signal
import socket
import subprocess
import sys
import tempfile
import time
import tty
from pathlib import Path

import numpy as np

from hil_setup import CLI, ROOT, bench_hil_toml, emulator

sys.path.insert(0, str(ROOT))  # this checkout's testbench, not an installed one

from testbench.log import review_hil  # noqa: E402
from testbench.log.logread import read_log  # noqa: E402


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _steal_s() -> float | None:
    """CPU time the hypervisor took from this VM so far, all CPUs (s); None off Linux."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _pct(d: dict | None, unit: str = "µs") -> str:
    if not d:
        return "n/a"
    return " ".join(f"{k} {d[k]:8.1f} {unit}" for k in ("p50", "p99", "max") if k in d)


def _fifo(priority: int) -> None:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError):
        pass


def _read_n(fd: int, n: int) -> bool:
    got = 0
    while got < n:
        select.select((fd,), (), ())
        data = os.read(fd, 256)
        if not data:
            return False
        got += len(data)
    return True


def echo_floor(kind: str, seconds: float) -> dict:
    """Round trips (µs) of a bare 13-byte command / 27-byte answer between two processes."""
    if kind == "pty":
        master, slave = os.openpty()
        tty.setraw(slave)
        host, board = slave, master
    else:
        a, b = socket.socketpair()
        host, board = a.detach(), b.detach()
    pid = os.fork()
    if pid == 0:  # the board: answer each command at once
        _fifo(55)
        while _read_n(board, 13):
            os.write(board, b"r" * 27)
        os._exit(0)
    _fifo(50)
    n = int(seconds * 1000)
    rtt = np.zeros(n)
    for i in range(n):
        t = time.monotonic_ns()
        os.write(host, b"c" * 13)
        _read_n(host, 27)
        rtt[i] = (time.monotonic_ns() - t) / 1e3
        time.sleep(max(0.0, 1e-3 - rtt[i] * 1e-6))
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass
    os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
    os.close(host)
    os.close(board)
    return {"p50": float(np.percentile(rtt, 50)), "p99": float(np.percentile(rtt, 99)),
            "max": float(rtt.max())}


def rep_dt_ns(stdout: str) -> int:
    try:
        return int(json.loads(stdout)["realtime"]["period_us"] * 1000)
    except (ValueError, KeyError, TypeError):
        return 1_000_000


def stall_counts(found: list) -> dict:
    """The runs of consecutive lost steps (testbench/log/review_hil.py stalls) in numbers."""
    runs = np.array([s.steps for s in found], dtype=int)
    if not runs.size:
        return {"stalls": 0, "longest": 0, "at_s": 0.0, "short": 0, "long": 0}
    i = int(np.argmax(runs))
    return {"stalls": int(runs.size), "longest": int(runs[i]), "at_s": found[i].at_s,
            "short": int(runs[runs <= 5].sum()), "long": int(runs[runs > 5].sum())}


# A stall of the run upsets the balanced leg late: after 50 ms stalls injected at rest
# (`emulate --fault stall@T:0.05`, 10 of them 3 s apart) it left the ±0.1° band in 4 of 10,
# 0.63-0.74 s after the stall, for about 1 s (the ``burst`` overrun policy, the only one then;
# bench/hil_stall_policy.py compares it with ``skip``, now the default). A stall from this long before a late excursion
# to its end counts as one that overlapped it, if it was at least STALL_MS long: the 2-3 ms
# ones at rest in a 60 s run here (at 40.6, 41.4 and 47.1 s) left the leg within 0.015° of
# its equilibrium for the 3 s after each. (10 ms, between the two, is a judgement.)
LOOKBACK_S = 1.5
STALL_MS = 10.0


class _LogRecording:
    """A read log as the recording testbench.criteria reads (``.t``, ``[signal]``)."""

    def __init__(self, data):
        self.data, self.t = data, data.channels["plant"].t

    def __getitem__(self, signal: str) -> np.ndarray:
        return self.data[signal]


def failed_criteria(data, scenario: str, sets: list[str], found: list) -> list[str]:
    """Lines on each criterion the run failed, as the run judged it (its message from the
    log's /events); for a failed recovery, what failed it after the deadline (outside
    then already, or back inside in time and out again later) and the stalls from
    LOOKBACK_S before that to its end."""
    from testbench.criteria import Recovery, late_excursion
    from testbench.scenario import load_scenario

    failed = {e.data.get("name"): e.message for e in data.events
              if e.kind == "criterion" and not e.data.get("passed", True)}
    if not failed:
        return []
    sc = load_scenario(ROOT / scenario, sets)
    run = data.metadata.get("run", {})
    eq = {"plant.theta1": float(run["equilibrium.theta1o"]),
          "plant.theta2": float(run["equilibrium.theta2o"])}
    rec = _LogRecording(data)
    lines = []
    for name, message in failed.items():
        lines.append(f"  FAILED {name}: {message}")
        cr = next((c for c in sc.criteria if c.name == name), None)
        if not isinstance(cr, Recovery):
            continue
        x = late_excursion(cr, rec, eq, sc.disturbances)
        if x is None:
            continue
        what = ("already outside at the deadline" if x.at_deadline else
                "back inside in time, then out again")
        lines.append(f"    outside the ±{cr.band_deg:g}° band after its deadline from "
                     f"{x.from_s:.3f} s to {x.to_s:.3f} s, by up to {x.worst_deg:.3f}° "
                     f"({x.signal}): {what}")
        near = [s for s in found if x.from_s - LOOKBACK_S <= s.at_s <= x.to_s]
        span = f"from {LOOKBACK_S:g} s before it to its end"
        if not near:
            lines.append(f"    no stall {span}: not the machine's stalls")
            continue
        worst = max(near, key=lambda s: s.late_ms)
        longest = (f"the longest {worst.late_ms:.1f} ms ({worst.steps} lost steps) at "
                   f"{worst.at_s:.3f} s")
        if worst.late_ms >= STALL_MS:
            lines.append(f"    a stall overlapped it: {len(near)} stalls {span}, {longest}")
        else:
            lines.append(f"    only short stalls {span} ({len(near)}, {longest}; under "
                         f"{STALL_MS:g} ms): not explained by a stall")
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--scenario", default="scenarios/leg_disturbance.toml")
    ap.add_argument("--floor-seconds", type=float, default=5.0,
                    help="length of each bare echo measurement (0: skip them)")
    ap.add_argument("--keep", metavar="PATH", help="keep the run's MCAP log at PATH (its "
                    "/clock channel has each step's lateness and compute time)")
    ap.add_argument("--no-pin", action="store_true",
                    help="pin neither the emulator nor the run loop to a CPU")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="passed on to the run (e.g. run.engine=python: the controller's "
                    "Python step, not its compiled block)")
    args = ap.parse_args()
    if args.floor_seconds > 0:
        for kind in ("pty", "socketpair"):
            la = os.getloadavg()[0]
            print(f"bare echo over a {kind:10s} {_pct(echo_floor(kind, args.floor_seconds))}"
                  f"   (load {la:.1f})", flush=True)
    load0 = os.getloadavg()
    steal0 = _steal_s()
    with tempfile.TemporaryDirectory() as tmp:
        toml = bench_hil_toml(Path(tmp) / "leg.toml", pin=not args.no_pin)
        log = Path(args.keep).resolve() if args.keep else Path(tmp) / "bench.mcap"
        sets = [f"run.stop_time={args.seconds:g}", *args.set]
        with emulator(args.scenario, pin=not args.no_pin) as emu:
            r = subprocess.run([*CLI, "run", args.scenario, "--plant", f"serial:{emu.port}",
                                "--hil", str(toml), *(a for x in sets for a in ("--set", x)),
                                "--json", "--quiet", "--out", str(log)],
                               cwd=ROOT, capture_output=True, text=True)
            cpu_run = _cpu_s()
        cpu_emu = _cpu_s() - cpu_run
        try:
            data = read_log(log)
            found = review_hil.stalls(data.channels["clock"], rep_dt_ns(r.stdout))
        except (OSError, KeyError, ValueError):
            data, found = None, None
        stalls = stall_counts(found) if found is not None else None
        failures = failed_criteria(data, args.scenario, sets, found or []) if data else []
    load1 = os.getloadavg()
    steal1 = _steal_s()
    rep = json.loads(r.stdout)
    rt = rep["realtime"] or {}
    link = (rt.get("links") or {}).get("plant") or {}
    summary = emu.events[-1]
    print(f"HIL run, {rep['steps']} steps at 1 kHz ({rep['outcome']}, exit {rep['exit_code']}) "
          f"on {os.cpu_count()} CPUs; load average (1/5/15 min) before "
          f"{load0[0]:.1f}/{load0[1]:.1f}/{load0[2]:.1f}, after "
          f"{load1[0]:.1f}/{load1[1]:.1f}/{load1[2]:.1f}")
    if rep.get("fault"):
        f = rep["fault"]
        print(f"  fault at step {f['step']}: {f['kind']} in {f['component']}: {f['message']}")
    for line in failures:
        print(line)
    host = rt.get("host")
    if host:
        cal = host["calibration"]
        print(f"  host before the run: {cal['wakeups']} sleeps woke late by "
              f"{_pct(cal['late_us'])} ({cal['late_periods']} a period late; PREEMPT_RT "
              f"{cal.get('rt_kernel')}): [realtime.{host['profile']}] limits")
    gap = (rt.get("links") or {}).get("controller")
    if gap:
        print(f"  controller stepped over {gap['gaps']} gaps, {gap['replayed_periods']} "
              "skipped periods (testbench/realtime_gap.py)")
    print(f"  lateness    {_pct(rt.get('lateness_us'))}   (target p99 < 200 µs)")
    print(f"  overruns {rt.get('overruns')}, lost steps {rt.get('lost_steps')} (target 0); "
          f"SCHED_FIFO {rt.get('sched_fifo')}, mlockall {rt.get('mlockall')}, "
          f"gc stopped {rt.get('gc_stopped')}, pinned to CPU {rt.get('cpu')}")
    if stalls:
        print(f"  stalls (runs of lost steps) {stalls['stalls']}: the longest {stalls['longest']} "
              f"steps at {stalls['at_s']:.3f} s; {stalls['short']} lost steps in stalls of "
              f"<= 5 steps, {stalls['long']} in longer ones")
    print(f"  compute     {_pct(rt.get('compute_us'))}   (step start to the wait)")
    print(f"  round trip  {_pct(link.get('round_trip_us'))}   (command written -> reading "
          f"decoded); {link.get('resends', 'n/a')} resends")
    sv = summary.get("service_us")
    print(f"  emulator    {_pct(sv)}   (answer time); {summary['bad_frames']} bad frames")
    print(f"  CPU time: run {cpu_run:.1f} s, emulator {cpu_emu:.1f} s, for "
          f"{rep['wall_s']:.1f} s of wall time; steal (CPU time the hypervisor took) "
          + (f"{(steal1 - steal0) * 1e3:.0f} ms" if steal0 is not None and steal1 is not None
             else "n/a"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
