"""What the live view costs a HIL run: step lateness with and without ``--live``.

    .venv/bin/python bench/live_hil.py [--seconds 20] [--repeat 2] [--rate 100]

Starts ``testbench emulate --pty`` (bench/hil_setup.py: pinned to CPU 0, the run loop to the
last CPU, overrun limit and watchdogs raised so a stall is measured instead of ending the
run) and runs ``testbench run scenarios/leg_disturbance.toml --plant serial:<pty>`` at 1 kHz
for ``--seconds``, in three modes, interleaved ``--repeat`` times so that a change in the
machine's load falls on all of them:

- ``off``: no live view;
- ``live``: ``--live 0 --live-rate RATE``, nobody connected (the throttle, the queue and the
  writer thread run; the SDK sends nothing);
- ``live+client``: the same with a WebSocket client subscribed to every channel, counting
  what it receives.

Prints per run the ``realtime`` statistics the run reports (lateness p50/p99/max in µs,
lost steps) and the load average, then the median of each over the runs of a mode.

First, what the run loop itself pays, in process and without a link (less at the mercy of
the load than a HIL run): ``on_step`` of the live observer on the leg's bus, per step, when
the rate limit holds a step back and when it lets one through, next to the MCAP logger's
``QueuedObserver.on_step`` (what a real-time run already pays for the log).

Never asserted: the numbers depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

from hil_setup import CLI, ROOT, bench_hil_toml, emulator

SCENARIO = "scenarios/leg_disturbance.toml"


def _client(url: str, counts: dict, stop: threading.Event) -> None:
    import websockets

    async def run():
        async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"],
                                      max_size=None) as ws:
            subs = 0
            while not stop.is_set():
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.5)
                except asyncio.TimeoutError:
                    continue
                except websockets.ConnectionClosed:
                    return
                if isinstance(frame, bytes):
                    sub = struct.unpack_from("<I", frame, 1)[0]
                    counts[sub] = counts.get(sub, 0) + 1
                    continue
                msg = json.loads(frame)
                if msg["op"] == "advertise":  # subscribe to everything advertised
                    subs_list = [{"id": subs + i + 1, "channelId": c["id"]}
                                 for i, c in enumerate(msg["channels"])]
                    subs += len(subs_list)
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs_list}))

    try:
        asyncio.run(run())
    except OSError:
        pass


def one_run(port: str, hil: Path, seconds: float, mode: str, rate: float, out: Path) -> dict:
    live = ["--live", "0", "--live-rate", str(rate)] if mode != "off" else []
    proc = subprocess.Popen([*CLI, "run", SCENARIO, "--plant", f"serial:{port}", "--hil",
                             str(hil), "--set", f"run.stop_time={seconds}", "--out", str(out),
                             "--json", *live], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    counts: dict = {}
    stop = threading.Event()
    thread = None
    if live:
        url = proc.stderr.readline().split()[1]
        if mode == "live+client":
            thread = threading.Thread(target=_client, args=(url, counts, stop), daemon=True)
            thread.start()
    out_text, _ = proc.communicate(timeout=seconds * 5 + 120)
    stop.set()
    if thread is not None:
        thread.join(timeout=5)
    report = json.loads(out_text)
    rt = report.get("realtime") or {}
    return {"mode": mode, "outcome": report["outcome"], "lateness_us": rt.get("lateness_us"),
            "lost_steps": rt.get("lost_steps"), "received": sum(counts.values()),
            "load": round(os.getloadavg()[0], 2)}


def loop_cost(n: int = 20000) -> None:
    """µs per on_step call as the run loop sees it (a thread drains behind it)."""
    import time

    import numpy as np

    from testbench.component import FunctionComponent
    from testbench.live import LiveAddress, live_observer
    from testbench.log.mcap_log import McapLogger
    from testbench.observer import RunInfo
    from testbench.realtime import QueuedObserver
    from testbench.system import System

    ctrl = FunctionComponent("controller", ["theta1", "theta2"], ["tau"], lambda t, u: [0.0])
    plant = FunctionComponent("plant", ["tau", "d1"], ["theta1", "theta2", "omega1",
                                                       "omega2"], lambda t, u: [0.0] * 4)
    system = System([ctrl, plant], ["plant.theta1 -> controller.theta1",
                                    "plant.theta2 -> controller.theta2",
                                    "controller.tau -> plant.tau"], externals=["plant.d1"])
    info = RunInfo("bench", 1_000_000, n * 1_000_000)
    bus = np.linspace(0.1, 1.0, system.size)

    def per_step(obs) -> float:
        obs.on_start(system, info, bus)
        t0 = time.perf_counter()
        for k in range(n):
            obs.on_step(k, (k + 1) * 1_000_000, bus)
        dt = (time.perf_counter() - t0) / n * 1e6
        obs.on_stop({})
        return dt

    with tempfile.TemporaryDirectory() as tmp:
        log = per_step(QueuedObserver(McapLogger(Path(tmp) / "x.mcap")))
    held = per_step(live_observer(LiveAddress("127.0.0.1", 0), 100.0))
    passed = per_step(live_observer(LiveAddress("127.0.0.1", 0), 0.0))
    print(f"run loop's cost per on_step: live view, step held back by --live-rate "
          f"{held:.2f} µs; every step let through (--live-rate 0) {passed:.2f} µs; the MCAP "
          f"logger's QueuedObserver {log:.2f} µs; load average {os.getloadavg()[0]:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--rate", type=float, default=100.0, help="--live-rate (0: every step)")
    args = ap.parse_args()
    loop_cost()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        hil = bench_hil_toml(Path(tmp) / "hil.toml", pin=True)
        with emulator(ROOT / SCENARIO) as emu:
            for r in range(args.repeat):
                for mode in ("off", "live", "live+client"):
                    row = one_run(emu.port, hil, args.seconds, mode, args.rate,
                                  Path(tmp) / "run.mcap")
                    rows.append(row)
                    lat = row["lateness_us"] or {}
                    print(f"{mode:12s} {row['outcome']:16s} lateness p50 {lat.get('p50')!s:>7} "
                          f"p99 {lat.get('p99')!s:>8} max {lat.get('max')!s:>8} µs  lost "
                          f"{row['lost_steps']!s:>4}  received {row['received']:6d}  load "
                          f"{row['load']}", flush=True)
    for mode in ("off", "live", "live+client"):
        mine = [r for r in rows if r["mode"] == mode and r["lateness_us"]]
        if mine:
            med = {k: statistics.median(r["lateness_us"][k] for r in mine)
                   for k in ("p50", "p99", "max")}
            lost = statistics.median(r["lost_steps"] for r in mine)
            print(f"{mode:12s} median of {len(mine)} runs: lateness p50 {med['p50']:.1f} p99 "
                  f"{med['p99']:.1f} max {med['max']:.1f} µs, lost steps {lost:.0f}")


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    main()
