"""Systems of third-party FMUs through the one master (System, Algorithm, runner.run).

- Dahlquist -> Feedthrough (FMI 2, FMI 3 and mixed): under Gauss-Seidel, Feedthrough steps
  after Dahlquist and copies its input to its output, so its output equals Dahlquist's x at
  every sample after t0 (exactly: a copy of a float64), and Dahlquist's x equals fmpy's run
  of it alone at the same step to 1e-9.
- A closed loop around FMI 3 StateSpace (array input u and output y, flattened onto the bus)
  with a Python controller u = K (r - y). Oracles: (1) the same loop written directly on
  fmpy's FMU3Slave API (setFloat64 / doStep / getFloat64 on the array variables), equal to
  1e-12 (the same FMU computes both; only the loop code differs); (2) physics: the closed
  loop x' = (A - B K) x + B K r is stable and settles at x_ss = -(A - BK)^-1 B K r; after
  20 s (closed-loop eigenvalues -1.5, -3 ± √2: slowest time constant 1/1.5 s, e^-30 of
  the start) the FMU's y is there to 1e-6 (at rest its integrator adds no error).
"""

from __future__ import annotations

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi3 import FMU3Slave

from testbench.component import FunctionComponent
from testbench.fmu import FmuComponent

from fmu_refs import ref_fmu, run_system


@pytest.mark.parametrize("v_src,v_dst", [(2, 2), (3, 3), (2, 3)])
def test_dahlquist_into_feedthrough(v_src: int, v_dst: int) -> None:
    src_path = ref_fmu(v_src, "Dahlquist")
    src = FmuComponent("d", src_path, {"k": 2.0})
    dst = FmuComponent("f", ref_fmu(v_dst, "Feedthrough"),
                       inputs=("Float64_continuous_input",),
                       outputs=("Float64_continuous_output",))
    h, n = 0.1, 50
    res = run_system([src, dst], ["d.x -> f.Float64_continuous_input"], round(h * 1e9), n)
    assert res.outcome == "passed", res.fault
    x, y = res.recorder["d.x"], res.recorder["f.Float64_continuous_output"]
    np.testing.assert_array_equal(y[1:], x[1:])
    ref = simulate_fmu(str(src_path), stop_time=n * h, step_size=h, output_interval=h,
                       fmi_type="CoSimulation", start_values={"k": 2.0}, output=["x"])
    assert len(ref) == n + 1
    assert np.max(np.abs(x - ref["x"])) <= 1e-9
    assert x[-1] < 1e-3 * x[0]  # it decays (k = 2: e^-10 exact, its Euler much the same)


A = np.array([[0.0, 1.0, 0.0], [-2.0, -3.0, 0.0], [0.0, 0.0, -1.0]])
K = np.diag([1.0, 2.0, 0.5])
R = np.array([1.0, 0.0, 1.0])
PARAMS = {"A": A.ravel().tolist(), "B": np.eye(3).ravel().tolist(),
          "C": np.eye(3).ravel().tolist(), "D": [0.0] * 9}


def fmpy_loop(path, h: float, n: int) -> np.ndarray:
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = FMU3Slave(guid=md.instantiationToken, unzipDirectory=extract(str(path)),
                  modelIdentifier="StateSpace", instanceName="oracle")
    s.instantiate()
    for name, values in PARAMS.items():
        s.setFloat64([vr[name]], values)
    s.enterInitializationMode(startTime=0.0)
    s.exitInitializationMode()
    ys = [s.getFloat64([vr["y"]], 3)]
    for k in range(n):
        u = K @ (R - np.array(ys[-1]))
        s.setFloat64([vr["u"]], list(u))
        s.doStep(k * h, h)
        ys.append(s.getFloat64([vr["y"]], 3))
    s.terminate()
    s.freeInstance()
    return np.array(ys)


def test_closed_loop_around_statespace() -> None:
    path = ref_fmu(3, "StateSpace")
    plant = FmuComponent("plant", path, PARAMS)
    assert plant.inputs == ("u[0]", "u[1]", "u[2]")
    assert plant.outputs == ("y[0]", "y[1]", "y[2]")
    ctl = FunctionComponent("ctl", [f"y{i}" for i in range(3)], [f"u{i}" for i in range(3)],
                            lambda t, y: K @ (R - y))
    conns = [f"plant.y[{i}] -> ctl.y{i}" for i in range(3)] + \
            [f"ctl.u{i} -> plant.u[{i}]" for i in range(3)]
    h, n = 0.01, 2000
    res = run_system([ctl, plant], conns, round(h * 1e9), n)
    assert res.outcome == "passed", res.fault
    y = np.column_stack([res.recorder[f"plant.y[{i}]"] for i in range(3)])
    oracle = fmpy_loop(path, h, n)
    assert np.max(np.abs(y - oracle)) <= 1e-12
    x_ss = -np.linalg.solve(A - K, K @ R)
    assert np.max(np.abs(y[-1] - x_ss)) <= 1e-6, (y[-1], x_ss)
    assert np.max(np.abs(y[0])) == 0.0  # x starts at 0 (C = I, D = 0)
