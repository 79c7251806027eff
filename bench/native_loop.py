"""The leg closed loop on the compiled path against a C loop stepping Leg.fmu alone, in one run.

    .venv/bin/python bench/native_loop.py [--steps N] [--repeats R]

Rows (CPU µs per 1 ms step: process time, all threads, so a shared machine's load does not
count waiting time; best of R, interleaved):
  C loop, Leg.fmu alone      fmi2SetReal / fmi2DoStep / fmi2GetReal in C (bench/c_loop.c)
  LQR leg, no log            testbench run loop: encoder + LQR + plant, scenario table, the
                             in-memory recorder (criteria need it), no MCAP
  LQR leg, MCAP              the same with the MCAP logger (every step, every signal)
  mu leg, no log / MCAP      the same with the mu controller
each on the compiled path (engine native) and the Python path (engine python), and the ratios
against the C loop (issue 17 §3 targets: LQR leg ≤ 1.5× without a log, ≤ 2× with MCAP; the mu
leg within 1.5× of the LQR's). Never asserted: the numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi2 import FMU2Slave, fmi2Real, fmi2ValueReference  # noqa: E402

from plant_models.build import ensure_built  # noqa: E402
from rigs.leg.assemble import assemble  # noqa: E402
from testbench.log.mcap_log import McapLogger  # noqa: E402
from testbench.runner import run  # noqa: E402
from testbench.scenario import load_scenario  # noqa: E402

DT = 1e-3


def c_loop_lib() -> ctypes.CDLL:
    out = ROOT / "build" / "native" / "c_loop.so"
    src = Path(__file__).with_name("c_loop.c")
    if not out.exists() or out.stat().st_mtime < src.stat().st_mtime:
        out.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run(["gcc", "-O2", "-shared", "-fPIC", "-o", str(out), str(src)], check=True)
    lib = ctypes.CDLL(str(out))
    lib.c_loop.restype = ctypes.c_double
    lib.c_loop.argtypes = [ctypes.c_void_p] * 4 + [
        ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t,
        ctypes.c_void_p, ctypes.c_int64, ctypes.c_double]
    return lib


def c_loop(path: Path, n: int, internal_step: float | None = None) -> float:
    md = read_model_description(str(path))
    unzip = extract(str(path))
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="c")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    vrs = {v.name: v.valueReference for v in md.modelVariables}
    if internal_step is not None:
        s.setReal([vrs["internal_step"]], [internal_step])
    s.enterInitializationMode()
    s.exitInitializationMode()
    vin = (fmi2ValueReference * 3)(*[vrs[x] for x in ("tau_knee", "d1", "d2")])
    vout = (fmi2ValueReference * 5)(*[vrs[x] for x in ("theta1", "theta2", "omega1", "omega2",
                                                      "com_x")])
    u, y = (fmi2Real * 3)(1.3347, 0.0, 0.0), (fmi2Real * 5)()
    addr = lambda f: ctypes.cast(f, ctypes.c_void_p).value  # noqa: E731
    lib = c_loop_lib()
    cpu = time.process_time()
    el = lib.c_loop(s.component, addr(s.dll.fmi2SetReal), addr(s.dll.fmi2DoStep),
                    addr(s.dll.fmi2GetReal), vin, 3, u, vout, 5, y, n, DT)
    cpu = time.process_time() - cpu
    s.terminate()
    s.freeInstance()
    assert el > 0, "the FMU returned an error"
    return cpu / n


def leg(scenario: str, n: int, engine: str, log: bool) -> float:
    sc = load_scenario(ROOT / "scenarios" / scenario,
                       [f"run.stop_time={n * DT}", f"run.engine={engine}"])
    asm = assemble(sc)
    with tempfile.TemporaryDirectory() as d:
        obs = [McapLogger(Path(d) / "b.mcap")] if log else []
        cpu = time.process_time()
        res = run(asm.algorithm, sc.run.n_steps, asm.info, obs, asm.externals, asm.edges)
        cpu = time.process_time() - cpu
    assert res.fault is None, res.fault
    return cpu / res.steps


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    path = ensure_built()["Leg"]
    cases = {"C loop, Leg.fmu alone": lambda: c_loop(path, a.steps),
             "C loop, internal_step 1 ms": lambda: c_loop(path, a.steps, 1e-3)}
    for engine in ("native", "python"):
        for label, sc in (("LQR", "leg_disturbance.toml"), ("mu", "leg_mu_disturbance.toml")):
            for log in (False, True):
                cases[f"{label} leg, {'MCAP' if log else 'no log'} [{engine}]"] = \
                    (lambda sc=sc, engine=engine, log=log: leg(sc, a.steps, engine, log))
    best = {k: float("inf") for k in cases}
    for _ in range(a.repeats):
        for k, f in cases.items():
            best[k] = min(best[k], f())
    c = best["C loop, Leg.fmu alone"]
    print(f"{time.strftime('%Y-%m-%d %H:%M')} UTC, {a.steps} steps of 1 ms, best of "
          f"{a.repeats}, load {os.getloadavg()[0]:.1f}")
    for k, v in best.items():
        print(f"{k:34s} {v * 1e6:7.2f} µs/step  {v / c:5.2f}x C loop")
    for engine in ("native", "python"):
        lq, mu = best[f"LQR leg, no log [{engine}]"], best[f"mu leg, no log [{engine}]"]
        print(f"[{engine}] mu leg / LQR leg (no log) {mu / lq:.2f}  (target ≤ 1.5)")


if __name__ == "__main__":
    main()
