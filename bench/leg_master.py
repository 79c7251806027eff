"""Speed of the master on Leg.fmu, measured in one run (ratios, not absolute targets).

    python bench/leg_master.py [--steps N]

Prints µs/step and steps/s of:
  doStep only           fmi2DoStep alone (the FMU's own cost)
  bare fmpy loop        fmpy's fmi2SetReal / fmi2DoStep / fmi2GetReal with reused ctypes arrays
  master, plant only    testbench run loop + algorithm + FmuComponent, inputs from the scenario table
  master, leg system    encoder + LQR controller + plant, no log
  master + MCAP         the same with the MCAP logger
  criteria evaluation   the scenario's pass/fail criteria on the recording, once per run
and the ratios: the master's own overhead per step (all but doStep and the controller's and
encoder model's arithmetic) against the bare loop's (all but doStep). Then the realtime factor of
`testbench run scenarios/leg_disturbance.toml --json` (50 s at 1 kHz, full logging).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi2 import FMU2Slave, fmi2Real, fmi2ValueReference  # noqa: E402

from plant_models.build import ensure_built  # noqa: E402
from testbench.algorithm import Algorithm  # noqa: E402
from rigs.leg.assemble import assemble  # noqa: E402
from testbench.fmu import FmuComponent  # noqa: E402
from testbench.log.mcap_log import McapLogger  # noqa: E402
from testbench.observer import RunInfo  # noqa: E402
from testbench.runner import run  # noqa: E402
from testbench.scenario import load_scenario  # noqa: E402
from testbench.system import System  # noqa: E402

DT = 1e-3
DT_NS = 1_000_000


def bare(path: Path, n: int, do_only: bool = False, clock=time.perf_counter) -> float:
    """Seconds per step of the bare loop by ``clock`` (wall; bench/native_loop.py also
    passes time.process_time)."""
    md = read_model_description(str(path))
    unzip = extract(str(path))
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bare")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    vrs = {v.name: v.valueReference for v in md.modelVariables}
    vin = (fmi2ValueReference * 3)(*[vrs[x] for x in ("tau_knee", "d1", "d2")])
    vout = (fmi2ValueReference * 5)(*[vrs[x] for x in ("theta1", "theta2", "omega1", "omega2",
                                                      "com_x")])
    bin_, bout = (fmi2Real * 3)(1.3347, 0.0, 0.0), (fmi2Real * 5)()
    comp = s.component
    t0 = clock()
    if do_only:
        for k in range(n):
            s.fmi2DoStep(comp, k * DT, DT, 1)
    else:
        for k in range(n):
            s.fmi2SetReal(comp, vin, 3, bin_)
            s.fmi2DoStep(comp, k * DT, DT, 1)
            s.fmi2GetReal(comp, vout, 5, bout)
    el = clock() - t0
    s.terminate()
    s.freeInstance()
    shutil.rmtree(unzip, ignore_errors=True)
    return el / n


def master_plant_only(path: Path, n: int) -> float:
    plant = FmuComponent("plant", path)
    system = System([plant], externals=["plant.tau_knee", "plant.d1", "plant.d2"])
    table = np.tile([1.3347, 0.0, 0.0], (n, 1))
    res = run(Algorithm(system, DT_NS), n, RunInfo("<bench>", DT_NS, n * DT_NS), (), table)
    return res.wall_s / res.steps


EVAL_S: list[float] = []  # wall time of each run's criteria evaluation (master_leg)


def master_leg(n: int, log: bool) -> tuple[float, float]:
    sc = load_scenario(ROOT / "scenarios" / "leg_disturbance.toml",
                       [f"run.stop_time={n * DT}"])
    asm = assemble(sc)
    u = np.array([1.5708, -0.05])
    ctrl_cost = 0.0
    for name in ("controller", "encoder"):  # the components' own arithmetic, measured alone
        comp = asm.system.component(name)
        comp.start(0)
        t0 = time.perf_counter()
        for k in range(n):
            comp.step(k * DT_NS, DT_NS, u)
        ctrl_cost += (time.perf_counter() - t0) / n
    observers = []
    tmp = None
    if log:
        tmp = tempfile.NamedTemporaryFile(suffix=".mcap", delete=False)
        observers.append(McapLogger(tmp.name))
    def timed_evaluate(recorder, faulted):
        t0 = time.perf_counter()
        try:
            return asm.evaluate(recorder, faulted)
        finally:
            EVAL_S.append(time.perf_counter() - t0)

    res = run(asm.algorithm, sc.run.n_steps, asm.info, observers, asm.externals, asm.edges,
              timed_evaluate)
    if tmp:
        os.unlink(tmp.name)
    return res.wall_s / res.steps, ctrl_cost


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=20000)
    n = ap.parse_args().steps
    path = ensure_built()["Leg"]
    rows = {}
    rows["doStep only"] = bare(path, n, do_only=True)
    rows["bare fmpy loop"] = bare(path, n)
    rows["master, plant only"] = master_plant_only(path, n)
    rows["master, leg system"], ctrl = master_leg(n, log=False)
    rows["master + MCAP"], _ = master_leg(n, log=True)
    rows["controller+encoder arithmetic"] = ctrl
    for name, sec in rows.items():
        print(f"{name:24s} {sec * 1e6:8.2f} µs/step  {1 / sec:10.0f} steps/s")
    do = rows["doStep only"]
    bare_over = rows["bare fmpy loop"] - do
    master_over = rows["master, leg system"] - do - ctrl
    print(f"bare loop overhead (set+get)          {bare_over * 1e6:6.2f} µs/step")
    print(f"master overhead (all but doStep and component arithmetic) "
          f"{master_over * 1e6:6.2f} µs/step  "
          f"ratio master/bare = {master_over / bare_over:.2f}")
    print(f"master plant-only overhead            {(rows['master, plant only'] - do) * 1e6:6.2f}"
          f" µs/step  ratio = {(rows['master, plant only'] - do) / bare_over:.2f}")
    print(f"MCAP logging cost                     "
          f"{(rows['master + MCAP'] - rows['master, leg system']) * 1e6:6.2f} µs/step")
    ev = min(EVAL_S)
    print(f"criteria evaluation (leg_disturbance's Fig. 6 criteria, {n} samples) "
          f"{ev * 1e3:6.2f} ms = {ev / (rows['master, leg system'] * n):.4f} of the run's wall "
          f"(target: 50 ms for a 50 s run)")
    with tempfile.TemporaryDirectory() as d:
        out = subprocess.run([sys.executable, "-m", "testbench.cli", "run",
                              str(ROOT / "scenarios" / "leg_disturbance.toml"), "--json",
                              "--out", str(Path(d) / "b.mcap")], capture_output=True, text=True,
                             cwd=ROOT)
        rep = json.loads(out.stdout)
        print(f"testbench run leg_disturbance --json: outcome {rep['outcome']}, "
              f"wall {rep['wall_s']} s for {rep['sim_time_s']} s, "
              f"realtime_factor {rep['realtime_factor']} (target >= 30)")


if __name__ == "__main__":
    main()
