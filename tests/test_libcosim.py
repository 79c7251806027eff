"""The same Leg.fmu, unchanged, in a second FMI master: libcosim (via libcosimpy).

Oracle: fmpy's co-simulation of the same FMU with the same 1 ms communication step. Both
masters drive the same binary with the same inputs and step sizes, so the results differ
only by how each master turns its clock into the double h passed to fmi2DoStep (libcosim
counts integer nanoseconds): tolerance 1e-9.
"""

from __future__ import annotations

import numpy as np
import pytest

libcosimpy = pytest.importorskip("libcosimpy", reason="libcosimpy cannot be imported")
from libcosimpy.CosimEnums import CosimExecutionState  # noqa: E402
from libcosimpy.CosimExecution import CosimExecution  # noqa: E402
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level  # noqa: E402
from libcosimpy.CosimObserver import CosimObserver  # noqa: E402
from libcosimpy.CosimSlave import CosimLocalSlave  # noqa: E402

from plant_models.leg.fmu_spec import LEG, REFERENCE, STATES  # noqa: E402

OUTPUTS = (*STATES, "com_x")
VR = {v.name: vr for vr, v in enumerate(LEG.variables)}
STEP_NS = 1_000_000  # 1 ms
STOP_S = 2.0


def run_libcosim(path) -> np.ndarray:
    """Rows [t, *OUTPUTS] after every 1 ms step, read through a last-value observer."""
    log_output_level(CosimLogLevel.WARNING)  # libcosim would print info lines per run
    execution = CosimExecution.from_step_size(STEP_NS)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    slave = CosimLocalSlave(fmu_path=str(path), instance_name="leg")
    index = execution.add_local_slave(slave)
    assert index >= 0, "libcosim refused the FMU"
    for name, value in REFERENCE.start_values.items():
        assert execution.real_initial_value(index, VR[name], value), name
    refs = [VR[n] for n in OUTPUTS]
    rows = []
    for k in range(1, int(round(STOP_S * 1e9 / STEP_NS)) + 1):
        assert execution.step(1), f"libcosim step {k} failed"
        rows.append([k * STEP_NS * 1e-9, *observer.last_real_values(index, refs)])
    status = execution.status()
    assert status.current_time == int(STOP_S * 1e9)
    assert status.state != CosimExecutionState.ERROR.value
    return np.array(rows)


def test_libcosim_runs_the_fmu_like_fmpy(fmu_path):
    import fmpy

    leg = fmu_path("Leg")
    cosim = run_libcosim(leg)
    res = fmpy.simulate_fmu(str(leg), fmi_type="CoSimulation", stop_time=STOP_S,
                            output_interval=STEP_NS * 1e-9, start_values=REFERENCE.start_values,
                            output=list(OUTPUTS))
    ref = np.column_stack([res[c] for c in ("time", *OUTPUTS)])[1:]  # fmpy also records t = 0
    assert cosim.shape == ref.shape
    np.testing.assert_allclose(cosim[:, 0], ref[:, 0], rtol=0, atol=1e-12)
    err = np.abs(cosim[:, 1:] - ref[:, 1:]).max()
    assert err < 1e-9, err
    assert np.ptp(cosim[:, 1]) > 0.1  # it moved


def test_libcosim_and_our_master_give_the_same_trajectory(fmu_path):
    """The unchanged FMU under libcosim and under testbench's own master (FmuComponent,
    Gauss-Seidel algorithm, run loop). Same binary, same 1 ms steps: tolerance 1e-9."""
    from testbench.algorithm import Algorithm
    from testbench.fmu import FmuComponent
    from testbench.observer import RunInfo
    from testbench.runner import run
    from testbench.system import System

    leg = fmu_path("Leg")
    cosim = run_libcosim(leg)
    sv = dict(REFERENCE.start_values)
    tau = sv.pop("tau_knee")
    plant = FmuComponent("plant", leg, sv, inputs=("tau_knee", "d1", "d2"), outputs=OUTPUTS)
    system = System([plant], externals=["plant.tau_knee", "plant.d1", "plant.d2"])
    n = int(round(STOP_S * 1e9 / STEP_NS))
    table = np.tile([tau, 0.0, 0.0], (n, 1))
    res = run(Algorithm(system, STEP_NS), n, RunInfo("<test>", STEP_NS, n * STEP_NS), (), table)
    assert res.outcome == "passed" and res.steps == n
    ours = np.column_stack([res.recorder[f"plant.{c}"] for c in OUTPUTS])[1:]
    np.testing.assert_allclose(res.recorder.t[1:], cosim[:, 0], rtol=0, atol=1e-12)
    err = np.abs(ours - cosim[:, 1:]).max()
    assert err < 1e-9, err
