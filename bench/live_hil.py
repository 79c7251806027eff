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
lost steps) and the load average. Never asserted: the numbers depend on the machine and on
what else runs on it.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--rate", type=float, default=100.0, help="--live-rate (0: every step)")
    args = ap.parse_args()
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
        mine = [r["lateness_us"] for r in rows if r["mode"] == mode and r["lateness_us"]]
        if mine:
            print(f"{mode:12s} median over runs: p50 "
                  f"{sorted(x['p50'] for x in mine)[len(mine) // 2]} p99 "
                  f"{sorted(x['p99'] for x in mine)[len(mine) // 2]} max "
                  f"{sorted(x['max'] for x in mine)[len(mine) // 2]} µs")


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    main()
