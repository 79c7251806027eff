"""Per-step cost of FmuComponent's paths against bare ctypes calls, measured in one run.

    python bench/fmu_paths.py [--steps N] [--fmus DIR]

Rows (µs/step, best of interleaved blocks, so load on a shared machine affects both sides):
  Leg.fmu FMI 2 CS        FmuComponent.step vs fmi2SetReal/fmi2DoStep/fmi2GetReal
  VanDerPol FMI 3 CS      FmuComponent.step vs fmi3DoStep/fmi3GetFloat64 (DIR/fmi3, the
                          Modelica Reference FMUs; default ../shared/fmus)
  BouncingBall FMI 3 ME   FmuComponent.step with one RK4 sub-step per 10 ms step (no bare
                          counterpart: the integrator is ours)
"""

from __future__ import annotations

import argparse
import ctypes
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from plant_models.build import ensure_built  # noqa: E402
from testbench.fmu import FmuComponent  # noqa: E402


def best_of(fns: dict, n: int, reps: int = 100) -> dict[str, float]:
    best = {k: float("inf") for k in fns}
    for _ in range(reps):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn(n)
            best[name] = min(best[name], (time.perf_counter() - t0) / n)
    return best


def stepper(c: FmuComponent, u: np.ndarray, dt_ns: int):
    k = [0]

    def run(n: int) -> None:
        step = c.step
        for i in range(k[0], k[0] + n):
            step(i * dt_ns, dt_ns, u)
        k[0] += n
    return run


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--fmus", type=Path, default=ROOT.parent / "shared" / "fmus")
    a = ap.parse_args()
    leg = FmuComponent("plant", ensure_built()["Leg"], inputs=("tau_knee", "d1", "d2"))
    bare = FmuComponent("bare", ensure_built()["Leg"], inputs=("tau_knee", "d1", "d2"))
    leg.start(0)
    bare.start(0)
    u = np.array([1.3347, 0.0, 0.0])
    dll, comp = bare._slave.dll, bare._comp
    k = [0]

    def bare2(n: int) -> None:
        for i in range(k[0], k[0] + n):
            dll.fmi2SetReal(comp, bare._in_vr, 3, bare._in_buf)
            dll.fmi2DoStep(comp, i * 1e-3, 1e-3, 1)
            dll.fmi2GetReal(comp, bare._out_vr, 5, bare._out_buf)
        k[0] += n
    r = best_of({"component": stepper(leg, u, 1_000_000), "bare": bare2}, a.steps)
    print(f"Leg.fmu FMI 2 CS       {r['component'] * 1e6:7.2f} µs/step  bare {r['bare'] * 1e6:7.2f}"
          f"  ratio {r['component'] / r['bare']:.2f}")
    vdp = a.fmus / "fmi3" / "VanDerPol.fmu"
    if not vdp.is_file():
        print(f"(no {vdp}: the FMI 3 rows need the Reference FMUs)")
        return
    c, b = FmuComponent("vdp", vdp), FmuComponent("bare", vdp)
    c.start(0)
    b.start(0)
    dll3, comp3 = b._slave.dll, b._comp
    flags = [ctypes.c_bool() for _ in range(3)]
    last = ctypes.c_double()
    refs = [ctypes.byref(f) for f in flags] + [ctypes.byref(last)]
    vr, buf = (ctypes.c_uint * 2)(1, 3), (ctypes.c_double * 2)()
    k3 = [0]

    def bare3(n: int) -> None:
        for i in range(k3[0], k3[0] + n):
            dll3.fmi3DoStep(comp3, i * 1e-3, 1e-3, True, *refs)
            dll3.fmi3GetFloat64(comp3, vr, 2, buf, 2)
        k3[0] += n
    r = best_of({"component": stepper(c, np.zeros(0), 1_000_000), "bare": bare3}, a.steps)
    print(f"VanDerPol FMI 3 CS     {r['component'] * 1e6:7.2f} µs/step  bare {r['bare'] * 1e6:7.2f}"
          f"  ratio {r['component'] / r['bare']:.2f}")
    ball = FmuComponent("ball", a.fmus / "fmi3" / "BouncingBall.fmu", interface="me")
    ball.start(0)
    r = best_of({"me": stepper(ball, np.zeros(0), 10_000_000)}, 100, reps=3)
    print(f"BouncingBall FMI 3 ME  {r['me'] * 1e6:7.2f} µs/step (10 ms, one RK4 sub-step)")


if __name__ == "__main__":
    main()
