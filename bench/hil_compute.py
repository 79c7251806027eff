"""What the compiled path could save a HIL step: the leg controller's step, Python against
the compiled state-space block, one step per call (as a real-time loop must call it).

    .venv/bin/python bench/hil_compute.py [--steps N] [--repeat R]

A HIL run (``--plant serial:…``) steps [clock statistics, controller, serial plant] once per
1 ms period, paced by the real-time clock; its per-step compute (``realtime.compute_us``) is
mostly the serial round trip to the board (bench/hil_realtime.py). Of those components only
the controller has a compiled kind (native_blocks.StateSpace: the LQR with its Kalman filter,
the μ controller); the plant is the serial device and stays Python. Here, per controller of
the shipped leg scenarios, on the encoder angles of a simulated run of the same scenario,
the time of one controller step (``time.perf_counter_ns`` around each call, p50/p99/max):

- ``python``: the controller as a HIL run stepped it before (``GapStepper`` around it, its ``step``);
- ``compiled_step``: the same with the controller wrapped by
  testbench/native_step.py (one ``tb_ss_step`` call through ctypes per step): what a HIL run
  steps now (``[run] engine = "python"``: the row above);
- ``Engine, one step a call``: an ``Engine`` over the controller alone, ``run(k, k + 1)``
  (the ctypes call, the external inputs written, the block, the bus row kept): what a
  real-time loop calling the compiled path every period would pay;
- ``compiled, in blocks``: the same in blocks of 256 (the simulation path), per step.

Both give the same torque bits (checked here on every step). Nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from testbench.algorithm import Algorithm  # noqa: E402
from testbench.native import Engine  # noqa: E402
from testbench.native_step import compiled_step  # noqa: E402
from testbench.realtime_gap import GapStepper  # noqa: E402
from testbench.rig import assemble  # noqa: E402
from testbench.runner import run  # noqa: E402
from testbench.scenario import load_scenario  # noqa: E402
from testbench.system import System  # noqa: E402

DT_NS = 1_000_000


def angles(name: str, steps: int):
    """The controller and the encoder angles it read in a simulated run of ``name``."""
    sc = load_scenario(ROOT / "scenarios" / f"{name}.toml",
                       [f"run.stop_time={steps * 1e-3 + 0.001}"])
    asm = assemble(sc)
    res = run(asm.algorithm, steps, asm.info, (), asm.externals, asm.edges)
    rec = res.recorder
    u = np.column_stack([rec["encoder.theta1"], rec["encoder.theta2"]])[1:steps + 1]
    return u, lambda: assemble(load_scenario(ROOT / "scenarios" / f"{name}.toml", [
        f"run.stop_time={steps * 1e-3 + 0.001}"])).system.components[1]


def pct(ns: np.ndarray) -> str:
    p50, p99, mx = np.percentile(ns, 50), np.percentile(ns, 99), ns.max()
    return f"{p50 / 1e3:7.2f} / {p99 / 1e3:7.2f} / {mx / 1e3:8.1f}"


def python_steps(make, u: np.ndarray, compiled: bool = False
                 ) -> tuple[np.ndarray, np.ndarray]:
    ctl = GapStepper(compiled_step(make()) if compiled else make())
    ctl.start(0)
    ns = np.zeros(len(u), dtype=np.int64)
    tau = np.zeros(len(u))
    clock = time.perf_counter_ns
    for k in range(len(u)):
        t0 = clock()
        y = ctl.step(k * DT_NS, DT_NS, u[k])
        ns[k] = clock() - t0
        tau[k] = y[0]
    return ns, tau


def compiled_steps(make, u: np.ndarray, block: int) -> tuple[np.ndarray, np.ndarray]:
    ctl = make()
    system = System([ctl], externals=[f"controller.{x}" for x in ctl.inputs])
    bus = system.new_bus()
    bus[system.external_idx] = u[0]
    alg = Algorithm(system, DT_NS)
    alg.start(bus)
    eng = Engine(alg, bus)
    if eng.n_native != 1:
        raise RuntimeError("the controller has no compiled kind here")
    ns = np.zeros(len(u) // block, dtype=np.int64)
    tau = np.zeros(len(u))
    slot = system.slot["controller.tau"]
    clock = time.perf_counter_ns
    for i, k in enumerate(range(0, len(u) - block + 1, block)):
        t0 = clock()
        n, exc = eng.run(k, k + block, u)
        ns[i] = clock() - t0
        if exc is not None:
            raise exc
        tau[k:k + block] = eng.rows[:n, slot]
    return ns / block, tau


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    print(f"{args.steps} controller steps, {args.repeat} interleaved repetitions (the "
          f"repetition with the lowest p50 shown); load average {os.getloadavg()[0]:.1f} "
          f"({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})")
    for name in ("leg_disturbance", "leg_mu_disturbance"):
        u, make = angles(name, args.steps)
        rows = {"python (GapStepper, as HIL)": lambda: python_steps(make, u),
                "compiled_step (HIL now)": lambda: python_steps(make, u, True),
                "Engine, one step a call": lambda: compiled_steps(make, u, 1),
                "compiled, in blocks of 256": lambda: compiled_steps(make, u, 256)}
        best: dict[str, np.ndarray] = {}
        taus = {}
        for _ in range(args.repeat):
            for label, fn in rows.items():
                ns, taus[label] = fn()
                if label not in best or np.median(ns) < np.median(best[label]):
                    best[label] = ns
        ref = taus["python (GapStepper, as HIL)"]
        print(f"\n{name}: controller step, µs p50 / p99 / max")
        for label, ns in best.items():
            same = np.array_equal(taus[label][:len(ref) // 256 * 256],
                                  ref[:len(ref) // 256 * 256])
            print(f"  {label:30} {pct(ns)}   same torque bits: {same}")


if __name__ == "__main__":
    main()
