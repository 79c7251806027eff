"""How long ``testbench review`` takes on a one-hour 1 kHz leg log (3.6 million steps).

    .venv/bin/python bench/review_speed.py [--hours H] [--keep PATH] [--log EXISTING.mcap]

The log is written by the real :class:`testbench.log.mcap_log.McapLogger` (lz4, its default
chunking) on the leg's real layout: encoder, controller and plant components with the signal
names a ``testbench run`` of scenarios/leg_disturbance.toml logs, the run metadata that
review reads (equilibrium, scenario, criteria band), disturbance edges in ``/events`` (a
0.2 N.m pulse every 60 s) and the result. The signals are a damped response to each pulse
plus full-precision noise, so every number is printed with 17 digits as in a real run.

Printed, all measured in this run: the time to write the log (not part of the target), the
log's size, the time of ``review.load`` (the fast reader) and of the whole in-process review
(load + metrics), the end-to-end ``testbench review --json`` subprocess, and the ratio
review_time / log_duration (target: 60 s for 3600 s, i.e. < 0.0167). For scale, it also
times ``testbench.log.logread.read_log`` (json per message through mcap.reader) on a one-minute
log and extrapolates.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from testbench.component import FunctionComponent  # noqa: E402
from testbench.log.mcap_log import McapLogger  # noqa: E402
from testbench.observer import Event, RunInfo  # noqa: E402
from testbench.system import System  # noqa: E402

DT_NS = 1_000_000
TH1O, TH2O = math.pi / 2, -0.054780591437034065  # the leg's equilibrium at θ1o = 90°
PERIOD_S = 60  # one pulse per minute


def leg_system() -> System:
    """The component and signal names of a real leg run (see rigs/leg/assemble.py)."""
    zero = lambda n: (lambda t, u: [0.0] * n)  # noqa: E731 - never stepped here
    enc = FunctionComponent("encoder", ["theta1", "theta2"], ["theta1", "theta2"], zero(2))
    ctrl = FunctionComponent("controller", ["theta1", "theta2"], ["tau"], zero(1))
    plant = FunctionComponent("plant", ["tau_knee", "d1", "d2"],
                              ["theta1", "theta2", "omega1", "omega2", "com_x"], zero(5))
    return System([enc, ctrl, plant],
                  ["plant.theta1 -> encoder.theta1", "plant.theta2 -> encoder.theta2",
                   "encoder.theta1 -> controller.theta1", "encoder.theta2 -> controller.theta2",
                   "controller.tau -> plant.tau_knee"], externals=["plant.d1", "plant.d2"])


def block(k0: int, n: int, rng: np.random.Generator, system: System) -> np.ndarray:
    """Bus rows for steps k0..k0+n-1: a damped swing after each pulse, plus noise."""
    t = (k0 + np.arange(n)) * 1e-3
    phase = np.mod(t, PERIOD_S)
    on = (phase >= 17) & (phase < 18)
    after = np.where(phase >= 17, phase - 17, 0.0)
    swing = np.where(phase >= 17, np.exp(-after / 1.2) * np.sin(3.0 * after), 0.0)
    rows = np.empty((n, system.size))
    noise = lambda: 1e-6 * rng.standard_normal(n)  # noqa: E731
    th1 = TH1O - math.radians(2.8) * swing + noise()
    th2 = TH2O + math.radians(12.0) * swing + noise()
    sig = {"plant.theta1": th1, "plant.theta2": th2,
           "plant.omega1": 3.0 * math.radians(2.8) * swing + noise(),
           "plant.omega2": -3.0 * math.radians(12.0) * swing + noise(),
           "plant.com_x": 0.01 * swing + noise(), "plant.d1": np.where(on, 0.2, 0.0),
           "plant.d2": np.zeros(n), "encoder.theta1": np.round(th1 / 1.25e-4) * 1.25e-4,
           "encoder.theta2": np.round(th2 / 2.5e-5) * 2.5e-5,
           "controller.tau": 1.3347 - 9.0 * swing + noise()}
    for i, name in enumerate(system.signal_names):  # the bus layout: outputs, then externals
        rows[:, i] = sig[name]
    return rows


def write_log(path: Path, hours: float) -> float:
    system = leg_system()
    n_steps = round(hours * 3600 * 1000)
    md = {"scenario": "scenarios/leg_disturbance.toml", "scenario.name": "leg_hour",
          "plant": "fmu:build/fmus/Leg.fmu", "controller": "lqr",
          "equilibrium.theta1o": repr(TH1O), "equilibrium.theta2o": repr(TH2O),
          "resolved.criteria[0].kind": "recovery", "resolved.criteria[0].band_deg": "0.1"}
    info = RunInfo("scenarios/leg_disturbance.toml", DT_NS, n_steps * DT_NS, md,
                   (("leg_disturbance.toml", (ROOT / "scenarios/leg_disturbance.toml")
                     .read_bytes()),))
    log = McapLogger(path)
    bus = system.new_bus()
    rng = np.random.default_rng(0)
    wall0 = time.perf_counter()
    bus[:] = block(0, 1, rng, system)[0]
    log.on_start(system, info, bus)
    size = PERIOD_S * 1000
    for k0 in range(0, n_steps, size):
        n = min(size, n_steps - k0)
        rows = block(k0 + 1, n, rng, system)
        t0_ns = k0 * DT_NS
        log.on_event(Event(t0_ns + 17_000_000_000, "disturbance_start", "scenario",
                           "0.2Nm_ccw: pulse", {"input": "d1", "shape": "pulse",
                                                "amplitude": 0.2, "label": f"pulse{k0 // size}"}))
        log.on_event(Event(t0_ns + 18_000_000_000, "disturbance_end", "scenario",
                           "0.2Nm_ccw: pulse", {"input": "d1", "shape": "pulse",
                                                "amplitude": 0.2, "label": f"pulse{k0 // size}"}))
        for j in range(n):
            bus[:] = rows[j]
            log.on_step(k0 + j, (k0 + j + 1) * DT_NS, bus)
    log.on_stop({"outcome": "passed", "exit_code": 0, "steps": n_steps,
                 "sim_time_s": n_steps * 1e-3, "fault": None, "criteria": []})
    return time.perf_counter() - wall0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--keep", help="write the synthetic log here and keep it")
    ap.add_argument("--log", help="review this existing log instead of writing one")
    args = ap.parse_args()
    from testbench.log import review
    from testbench.log.logread import read_log

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(args.log or args.keep or Path(tmp) / "hour.mcap")
        if not args.log:
            wrote = write_log(path, args.hours)
            print(f"wrote {path}: {args.hours:g} h at 1 kHz in {wrote:.1f} s")
        size = os.path.getsize(path)
        print(f"load average before: {' '.join(f'{x:.1f}' for x in os.getloadavg())} "
              f"({os.cpu_count()} CPUs; wall times stretch when other work shares them)")
        c0, t0 = time.process_time(), time.perf_counter()
        log, plant = review.load(path)
        c1, t1 = time.process_time(), time.perf_counter()
        report = review.summarize(log, plant)
        c2, t2 = time.process_time(), time.perf_counter()
        duration = report["duration_s"]
        print(f"log: {size / 1e6:.0f} MB, {log.data.message_count} messages, "
              f"{duration:.0f} s of scenario time, {len(report['disturbances'])} disturbances")
        print(f"review.load (fast reader, plant channel + events): {t1 - t0:6.2f} s wall, "
              f"{c1 - c0:6.2f} s CPU")
        print(f"review.summarize (metrics):                        {t2 - t1:6.2f} s wall, "
              f"{c2 - c1:6.2f} s CPU")
        runs = {}
        with tempfile.TemporaryDirectory() as out_dir:
            png = Path(out_dir) / "hour.png"
            for name, extra in (("review --json", []),
                                ("review --json --against SAME --plot PNG",
                                 ["--against", str(path), "--plot", str(png)])):
                cmd = [sys.executable, "-m", "testbench.cli", "review", "--json", str(path),
                       *extra]
                t3 = time.perf_counter()
                out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
                runs[name] = time.perf_counter() - t3
                if out.returncode != 0:
                    print(out.stderr)
                    raise SystemExit(f"testbench {name} exited {out.returncode}")
                print(f"testbench {name} (subprocess, end to end): {runs[name]:.2f} s")
        ratio = runs["review --json"] / duration
        print(f"ratio review_time / log_duration = {ratio:.5f} "
              f"({'under' if ratio < 60 / 3600 else 'OVER'} the 60 s per hour target, "
              f"{60 / 3600:.5f})")
        if not args.log:
            minute = Path(tmp) / "minute.mcap"
            write_log(minute, 1 / 60)
            t5 = time.perf_counter()
            read_log(minute)
            t6 = time.perf_counter()
            t7 = time.perf_counter()
            review.load(minute)
            t8 = time.perf_counter()
            print(f"for scale, one minute: logread.read_log {t6 - t5:.2f} s "
                  f"(ratio {(t6 - t5) / 60:.4f}, ~{(t6 - t5) * 60:.0f} s per hour), "
                  f"review.load {t8 - t7:.3f} s")


if __name__ == "__main__":
    main()
