"""The leg closed loop on the compiled path against a C loop stepping Leg.fmu alone, in one run.

    .venv/bin/python bench/native_loop.py [--steps N] [--repeats R] [--engines native,python]

Rows (µs per 1 ms step, CPU and wall; best of R, the cases interleaved):
  C loop, Leg.fmu alone      fmi2SetReal / fmi2DoStep / fmi2GetReal in C (bench/c_loop.c)
  bare fmpy loop             the same three calls from a Python loop through fmpy
                             (bench/leg_master.py's ``bare``)
  LQR leg, no log            testbench run loop: encoder + LQR + plant, scenario table, the
                             in-memory recorder (criteria need it), no MCAP
  LQR leg, MCAP              the same with the MCAP logger (every step, every signal, lz4),
                             its blocks encoded and written on the writer thread
  LQR leg, MCAP, no thread   the same logger with ``thread=False`` (encoded in the run's thread)
  mu leg, ...                the same with the mu controller
each on the compiled path (engine native) and the Python path (engine python), and the ratios
against the C loop (issue 17 §3 targets: LQR leg ≤ 1.5× without a log, ≤ 2× with MCAP, and
with MCAP faster than the bare fmpy loop by ≥ 1.3×; the mu leg within 1.5× of the LQR's).
CPU is ``time.process_time`` (all threads of the process: a writer thread's work counts, a
shared machine's waiting does not); wall is ``time.perf_counter`` (what the writer thread
shortens, and what the load of a shared machine lengthens: read it with the load printed).
Never asserted: the numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi2 import FMU2Slave, fmi2Real, fmi2ValueReference  # noqa: E402

from leg_master import bare  # noqa: E402  (bench/, the script's folder, is on sys.path)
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


def c_loop(path: Path, n: int, internal_step: float | None = None) -> tuple[float, float]:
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
    cpu, wall = time.process_time(), time.perf_counter()
    el = lib.c_loop(s.component, addr(s.dll.fmi2SetReal), addr(s.dll.fmi2DoStep),
                    addr(s.dll.fmi2GetReal), vin, 3, u, vout, 5, y, n, DT)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    s.terminate()
    s.freeInstance()
    shutil.rmtree(unzip, ignore_errors=True)
    assert el > 0, "the FMU returned an error"
    return cpu / n, wall / n


def fmpy_bare(path: Path, n: int) -> tuple[float, float]:
    """(CPU, wall) per step of bench/leg_master.py's bare fmpy loop: two runs, one per clock
    (a clock read inside the loop would cost more than the loop)."""
    return bare(path, n, clock=time.process_time), bare(path, n)


def leg(scenario: str, n: int, engine: str, log: str) -> tuple[float, float]:
    sc = load_scenario(ROOT / "scenarios" / scenario,
                       [f"run.stop_time={n * DT}", f"run.engine={engine}"])
    asm = assemble(sc)
    with tempfile.TemporaryDirectory() as d:
        obs = [McapLogger(Path(d) / "b.mcap", thread=log == "thread")] if log else []
        cpu, wall = time.process_time(), time.perf_counter()
        res = run(asm.algorithm, sc.run.n_steps, asm.info, obs, asm.externals, asm.edges)
        cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    assert res.fault is None, res.fault
    return cpu / res.steps, wall / res.steps


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--engines", default="native,python")
    a = ap.parse_args()
    path = ensure_built()["Leg"]
    cases = {"C loop, Leg.fmu alone": lambda: c_loop(path, a.steps),
             "C loop, internal_step 1 ms": lambda: c_loop(path, a.steps, 1e-3),
             "bare fmpy loop, Leg.fmu alone": lambda: fmpy_bare(path, a.steps)}
    logs = {"": "no log", "thread": "MCAP", "sync": "MCAP, no thread"}
    for engine in a.engines.split(","):
        for label, sc in (("LQR", "leg_disturbance.toml"), ("mu", "leg_mu_disturbance.toml")):
            for log, what in logs.items():
                if engine == "python" and log == "sync":
                    continue  # the Python path's on_step never uses the thread
                cases[f"{label} leg, {what} [{engine}]"] = \
                    (lambda sc=sc, engine=engine, log=log: leg(sc, a.steps, engine, log))
    best = {k: [float("inf")] * 2 for k in cases}
    loads = [os.getloadavg()[0]]
    for _ in range(a.repeats):
        for k, f in cases.items():
            best[k] = [min(x, y) for x, y in zip(best[k], f())]
        loads.append(os.getloadavg()[0])
    c = best["C loop, Leg.fmu alone"]
    print(f"{time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC, {a.steps} steps of 1 ms, "
          f"best of {a.repeats}, load average (1 min) {min(loads):.1f}-{max(loads):.1f}")
    print(f"{'':40s} {'CPU µs':>8s} {'× C':>6s} {'wall µs':>8s} {'× C':>6s}")
    for k, (cpu, wall) in best.items():
        print(f"{k:40s} {cpu * 1e6:8.2f} {cpu / c[0]:6.2f} {wall * 1e6:8.2f} {wall / c[1]:6.2f}")
    for engine in a.engines.split(","):
        lq, mu = best[f"LQR leg, no log [{engine}]"], best[f"mu leg, no log [{engine}]"]
        lm, mm = best[f"LQR leg, MCAP [{engine}]"], best[f"mu leg, MCAP [{engine}]"]
        fm = best["bare fmpy loop, Leg.fmu alone"]
        print(f"[{engine}] mu leg / LQR leg: no log {mu[0] / lq[0]:.2f} CPU, "
              f"{mu[1] / lq[1]:.2f} wall; MCAP {mm[0] / lm[0]:.2f} CPU, {mm[1] / lm[1]:.2f} "
              f"wall (target ≤ 1.5)")
        print(f"[{engine}] bare fmpy loop / LQR leg with MCAP: {fm[0] / lm[0]:.2f} CPU, "
              f"{fm[1] / lm[1]:.2f} wall (target ≥ 1.3)")


if __name__ == "__main__":
    main()
