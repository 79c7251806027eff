"""A controller's compiled block stepped one call at a time (testbench/native_step.py), as a
HIL run steps its controller (rigs/leg/assemble.py on a ``serial:`` plant).

Oracle: the compiled block computes the component's own step bit for bit
(testbench/native_blocks.py: numpy's BLAS calls, numpy's elementwise order), so the torques
are compared exactly, on the encoder angles of a simulated run of each shipped leg scenario.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from testbench import native_build
from testbench.errors import ComponentError
from testbench.native_step import CompiledStep, compiled_step
from testbench.realtime_gap import GapStepper
from testbench.rig import assemble
from testbench.runner import run
from testbench.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
DT_NS = 1_000_000
N = 3000

pytestmark = pytest.mark.skipif(native_build.library() is None,
                                reason="the compiled loop could not be built (gcc missing?)")


def scenario(name: str):
    return load_scenario(ROOT / "scenarios" / f"{name}.toml", [f"run.stop_time={N / 1e3}"])


@pytest.mark.parametrize("name", ["leg_disturbance", "leg_mu_disturbance"])
def test_the_compiled_step_gives_the_controllers_bits_and_survives_gaps(fmu_path, name):
    fmu_path("Leg")
    asm = assemble(scenario(name))
    rec = run(asm.algorithm, N, asm.info, (), asm.externals, asm.edges).recorder
    u = np.column_stack([rec["encoder.theta1"], rec["encoder.theta2"]])[1:]
    assert np.isfinite(u).all()
    # a HIL run's controller: GapStepper around it; skip periods 1000-1049 (a 50 ms stall)
    ks = [k for k in range(N) if not 1000 <= k < 1050]
    taus = []
    for compiled in (True, False):
        ctl = assemble(scenario(name)).system.components[1]
        wrapped = compiled_step(ctl) if compiled else ctl
        assert compiled is False or isinstance(wrapped, CompiledStep)
        c = GapStepper(wrapped)
        c.start(0)
        assert not compiled or wrapped.compiled
        taus.append([float(c.step(k * DT_NS, DT_NS, u[k])[0]) for k in ks])
        assert c.gaps == 1 and c.replayed == 50
    assert taus[0] == taus[1]
    assert max(map(abs, taus[0])) > 0.1  # the pulses moved it: not a trivial comparison


def test_a_non_finite_torque_is_the_same_fault_and_safe_stop_zeroes_it(fmu_path):
    fmu_path("Leg")
    msgs = []
    for compiled in (True, False):
        ctl = assemble(scenario("leg_disturbance")).system.components[1]
        c = compiled_step(ctl) if compiled else ctl
        c.start(0)
        y = c.step(0, DT_NS, np.array([math.pi / 2, -0.05]))
        assert y[0] != 0.0
        c.safe_stop()
        assert y[0] == 0.0  # the output a caller holds reads zero torque
        with pytest.raises(ComponentError) as e, np.errstate(over="ignore"):
            c.step(DT_NS, DT_NS, np.array([1e306, 1e306]))  # x the LQR's gains: overflows
        msgs.append(str(e.value))
    assert msgs[0] == msgs[1] == "controller: non-finite torque command at t = 0.001000 s"


def test_a_component_without_a_block_is_left_alone():
    from testbench.component import FunctionComponent

    c = FunctionComponent("ctl", ["y"], ["u"], lambda t, u: [0.0])
    assert compiled_step(c) is None


@pytest.mark.parametrize("engine", ["native", "python"])
def test_a_hil_run_steps_its_controller_compiled_unless_engine_is_python(fmu_path, engine):
    """Assembled only (the port opens at start): [clock statistics, controller, plant]."""
    fmu_path("Leg")
    sc = load_scenario(ROOT / "scenarios" / "leg_disturbance.toml",
                       ['run.plant="serial:/dev/null-never-opened"', f"run.engine={engine}"])
    ctl = assemble(sc, str(ROOT / "hil" / "leg.toml")).system.components[1]
    assert isinstance(ctl, GapStepper)
    assert isinstance(ctl.inner, CompiledStep) == (engine == "native")
