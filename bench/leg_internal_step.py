"""Leg.fmu's internal RK4 step: its error against a tight reference, its cost, and what it
does to the scenarios' results, in one run.

    .venv/bin/python bench/leg_internal_step.py [--steps 1e-4,2e-4,2.5e-4,5e-4,1e-3]

For each internal step (the FMU parameter ``internal_step``; default 1e-4 s, 10 RK4 sub-steps
per 1 ms step, 40 derivative evaluations):
  vs csv   max |FMU - oracle| over plant_models/leg/reference.csv (the leg falling from near
           the equilibrium for 5 s, θ sweeping over 1 rad: faster and larger than any scenario;
           the oracle is DOP853 at 1e-12, tests/test_leg_fmu.py; the file's printed digits
           floor this at ~1e-10), rad / rad/s / m
  vs 1e-6  the same against the FMU at internal_step 1e-6 s (full precision, in memory)
  cost     CPU µs per 1 ms step of the plant alone on the compiled path (best of 3)
  results  the criteria values of leg_disturbance (LQR) and leg_mu_disturbance (mu)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from plant_models.build import ensure_built  # noqa: E402
from plant_models.leg.fmu_spec import LEG, REFERENCE  # noqa: E402
from testbench.algorithm import Algorithm  # noqa: E402
from rigs.leg.assemble import assemble  # noqa: E402
from testbench.fmu import FmuComponent  # noqa: E402
from testbench.observer import RunInfo  # noqa: E402
from testbench.runner import run  # noqa: E402
from testbench.scenario import load_scenario  # noqa: E402
from testbench.system import System  # noqa: E402

DT_NS = 1_000_000
OUT = ("theta1", "theta2", "omega1", "omega2", "com_x")


def open_loop(path: Path, h: float, n: int | None = None) -> tuple[float, float, np.ndarray]:
    sv = dict(REFERENCE.start_values)
    tau = sv.pop("tau_knee")
    ref = np.loadtxt(LEG.folder / LEG.reference_csv, delimiter=",", skiprows=1)
    n = n or int(round(REFERENCE.stop_time / 1e-3))
    plant = FmuComponent("plant", path, {**sv, "internal_step": h}, outputs=OUT)
    system = System([plant], externals=["plant.tau_knee", "plant.d1", "plant.d2"])
    table = np.tile([tau, 0.0, 0.0], (n, 1))
    cpu = time.process_time()
    res = run(Algorithm(system, DT_NS), n, RunInfo("<bench>", DT_NS, n * DT_NS), (), table)
    cpu = time.process_time() - cpu
    rows = res.recorder.data[: res.recorder._n: 10, : len(OUT)]
    err = float(np.abs(rows[: len(ref)] - ref[:, 1:]).max())
    return err, cpu / res.steps, rows


def closed_loop(name: str, h: float) -> list[str]:
    sc = load_scenario(ROOT / "scenarios" / name, [f"plant.internal_step={h}"])
    asm = assemble(sc)
    res = run(asm.algorithm, sc.run.n_steps, asm.info, [], asm.externals, asm.edges,
              asm.evaluate)
    return [f"{'P' if c.passed else 'F'} {c.value:.4g}" for c in res.criteria
            if c.name != "no_fault"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", default="1e-5,1e-4,2e-4,2.5e-4,5e-4,1e-3")
    hs = [float(x) for x in ap.parse_args().steps.split(",")]
    path = ensure_built()["Leg"]
    print(f"{'internal step':>13s} {'sub-steps':>9s} {'vs csv':>9s} {'vs 1e-6':>9s} "
          f"{'µs/step':>8s}  leg_disturbance (LQR) | leg_mu_disturbance (mu): criteria values")
    tight = open_loop(path, 1e-6)[2]
    for h in hs:
        err, _, rows = open_loop(path, h)
        err_tight = float(np.abs(rows - tight).max())
        cost = min(open_loop(path, h, 20000)[1] for _ in range(3))
        lqr = closed_loop("leg_disturbance.toml", h)
        mu = closed_loop("leg_mu_disturbance.toml", h)
        print(f"{h:13.2g} {int(np.ceil(1e-3 / h - 1e-9)):9d} {err:9.2e} {err_tight:9.2e} "
              f"{cost * 1e6:8.2f}  "
              f"{', '.join(lqr)} | {', '.join(mu)}")


if __name__ == "__main__":
    main()
