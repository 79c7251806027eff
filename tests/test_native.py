"""The compiled stepping loop (testbench/native.py) against the Python path (algorithm.py).

Oracle: issue 17 asks for the same trajectory to the last bit for the same components and
order, so the comparisons here are exact (``np.array_equal``, NaN equal to NaN), on the real
Leg, Biped and Reference FMUs. That is not a digit of one BLAS kernel: both paths run on the
same machine with the same BLAS, and the compiled state-space block calls the BLAS functions
numpy calls for ``@`` (testbench/native_blocks.py), so the two agree under any kernel
(tests/kernels.sh runs this file under each). Faults are compared field by field: the same
kind, component, step, time and message on both paths.
"""

from __future__ import annotations

import logging
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from controllers.lqr import make_lqr
from controllers.registry import ControllerContext
from testbench import native_build
from testbench.algorithm import Algorithm
from testbench.rig import assemble
from testbench.component import FunctionComponent
from testbench.fmu import FmuComponent
from testbench.log.mcap_log import McapLogger
from testbench.native import K_FMU2, K_FMU3, K_PY, K_QUANT, K_SS, Engine
from testbench.observer import RunInfo
from testbench.runner import run
from testbench.scenario import load_scenario
from testbench.system import System

from fmu_refs import ref_fmu

ROOT = Path(__file__).resolve().parents[1]
DT_NS = 1_000_000

pytestmark = pytest.mark.skipif(native_build.library() is None,
                                reason="the compiled loop could not be built (gcc missing?)")


def kinds(algorithm: Algorithm) -> list[int]:
    """The node kind the compiled loop gives each component (after a fresh start)."""
    bus = algorithm.system.new_bus()
    algorithm.start(bus)
    try:
        return [n.kind for n in Engine(algorithm, bus).nodes]
    finally:
        for c in algorithm.system.components:
            c.close()


def leg_run(name: str, engine: str, sets=(), out=None):
    sc = load_scenario(ROOT / "scenarios" / f"{name}.toml", [*sets, f"run.engine={engine}"])
    asm = assemble(sc)
    obs = [McapLogger(out)] if out else []
    res = run(asm.algorithm, sc.run.n_steps, asm.info, obs, asm.externals, asm.edges,
              asm.evaluate)
    return asm, res


def same_run(a, b) -> None:
    ra, rb = a.recorder, b.recorder
    assert (a.outcome, a.steps, a.fault) == (b.outcome, b.steps, b.fault)
    assert np.array_equal(ra.t_ns[:ra._n], rb.t_ns[:rb._n])
    assert np.array_equal(ra.data[:ra._n], rb.data[:rb._n], equal_nan=True)
    assert [c.to_json() for c in a.criteria] == [c.to_json() for c in b.criteria]


# ------------------------------------------------------------------ the leg, bit for bit
LEG_CASES = {
    # the LQR and mu scenarios as shipped, through the first pulse (18 s ends the 0.2 N.m one)
    "lqr": ("leg_disturbance", ["run.stop_time=20"]),
    "mu": ("leg_mu_disturbance", ["run.stop_time=20"]),
    # clipping: a 5 N.m limit is hit by the pulses (peak 12.7 N.m with 13.3)
    "lqr_clipped": ("leg_disturbance", ["run.stop_time=20", "controller.torque_limit=5"]),
    "mu_observer_clipped": ("leg_mu_disturbance", ["run.stop_time=20",
                                                   "controller.torque_limit=5",
                                                   'controller.antiwindup="observer"']),
    # a 500 Hz controller and encoder over the 1 kHz plant
    "lqr_divider": ("leg_disturbance", ["run.stop_time=20", "controller.rate_hz=500"]),
}


@pytest.mark.parametrize("case", sorted(LEG_CASES))
def test_the_leg_runs_to_the_same_bits_on_both_paths(fmu_path, case):
    fmu_path("Leg")
    name, sets = LEG_CASES[case]
    _, native = leg_run(name, "native", sets)
    _, python = leg_run(name, "python", sets)
    assert native.outcome != "fault", native.fault
    same_run(native, python)
    # every component of the leg was compiled: encoder, controller, plant
    assert kinds(assemble(load_scenario(ROOT / "scenarios" / f"{name}.toml", sets)).algorithm) \
        == [K_QUANT, K_SS, K_FMU2]
    if "clipped" in case:  # the clipping branch really ran
        tau = native.recorder["controller.tau"]
        assert np.isclose(np.abs(tau).max(), 5.0, rtol=0, atol=1e-12)


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_the_general_form_leg_with_a_python_pid_runs_to_the_same_bits(fmu_path, algorithm):
    """scenarios/general_leg.toml: a Python PID (every 2 ms) around the compiled Leg FMU."""
    import tomllib

    from testbench.general import load_general

    fmu_path("Leg")
    path = ROOT / "scenarios" / "general_leg.toml"
    runs = []
    for engine in ("native", "python"):
        doc = tomllib.loads(path.read_text())
        doc["run"].update(engine=engine, algorithm=algorithm)
        a = load_general(doc, path.parent, str(path)).assembly
        runs.append(run(a.algorithm, len(a.externals), a.info, [], a.externals, a.edges,
                        a.evaluate))
        if engine == "native":
            assert kinds(load_general(doc, path.parent, str(path)).assembly.algorithm) == \
                [K_PY, K_FMU2]
    same_run(*runs)
    assert runs[0].outcome == "passed" and runs[0].steps == 10_000


def test_a_noisy_encoder_stays_a_python_call_inside_the_compiled_loop(fmu_path):
    fmu_path("Leg")
    sets = ["run.stop_time=5", "sensors.theta1_noise_std=1e-4", "sensors.theta2_noise_std=1e-4"]
    _, native = leg_run("leg_settle", "native", sets)
    _, python = leg_run("leg_settle", "python", sets)
    same_run(native, python)
    sc = load_scenario(ROOT / "scenarios" / "leg_settle.toml", sets)
    assert kinds(assemble(sc).algorithm) == [K_PY, K_SS, K_FMU2]


def test_the_log_holds_the_same_messages_on_both_paths(fmu_path, tmp_path):
    """Every message (channel, log time, bytes) and every event of the MCAP log."""
    fmu_path("Leg")
    logs = {}
    for engine in ("native", "python"):
        out = tmp_path / f"{engine}.mcap"
        leg_run("leg_mu_disturbance", engine, ["run.stop_time=12"], out)
        with open(out, "rb") as f:
            logs[engine] = [(ch.topic, m.log_time, m.data)
                            for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]
    assert len(logs["native"]) > 3 * 12_000
    assert logs["native"] == logs["python"]


def test_the_biped_runs_to_the_same_bits_on_both_paths(fmu_path):
    """The HZD controller is a Python component: called back from the compiled loop."""
    fmu_path("Biped")
    runs = {}
    for engine in ("native", "python"):
        sc = load_scenario(ROOT / "scenarios" / "biped_walk.toml",
                           ["run.stop_time=1.5", f"run.engine={engine}"])
        asm = assemble(sc)
        runs[engine] = run(asm.algorithm, sc.run.n_steps, asm.info, [], asm.externals,
                           asm.edges)
    same_run(runs["native"], runs["python"])
    assert runs["native"].steps == 7500
    sc = load_scenario(ROOT / "scenarios" / "biped_walk.toml", ["run.stop_time=1.5"])
    assert kinds(assemble(sc).algorithm) == [K_PY, K_FMU2]


@pytest.mark.parametrize("version", [2, 3])
def test_reference_fmus_chained_run_to_the_same_bits(version):
    """VanDerPol -> Feedthrough (FMI 2 and FMI 3 co-simulation), externals from a table."""
    vdp, ft = ref_fmu(version, "VanDerPol"), ref_fmu(version, "Feedthrough")
    n = 3000
    results = []
    for engine in ("native", "python"):
        a = FmuComponent("vdp", vdp, {"mu": 2.0})
        b = FmuComponent("ft", ft, inputs=["Float64_continuous_input"],
                         outputs=["Float64_continuous_output"])
        system = System([a, b], ["vdp.x0 -> ft.Float64_continuous_input"])
        alg = Algorithm(system, DT_NS, engine=engine)
        results.append(run(alg, n, RunInfo("<test>", DT_NS, n * DT_NS)))
        if engine == "native":
            assert kinds(Algorithm(System([FmuComponent("vdp", vdp, {"mu": 2.0})]), DT_NS)) \
                == [K_FMU2 if version == 2 else K_FMU3]
    same_run(*results)
    assert results[0].outcome == "passed" and results[0].steps == n


# ------------------------------------------------------------------ faults
def plant_with_table(bad_from: int, value: float, n: int):
    plant = FmuComponent("plant", ROOT / "build" / "fmus" / "Leg.fmu")
    system = System([plant], externals=["plant.tau_knee", "plant.d1", "plant.d2"])
    table = np.tile([1.3347, 0.0, 0.0], (n, 1))
    table[bad_from:, 0] = value
    return system, table


def test_an_fmi_error_inside_a_block_names_the_component_step_and_time(fmu_path, tmp_path):
    """A torque of 1e300 N.m makes the Leg FMU's state non-finite: fmi2DoStep returns Error
    (plant_models/fmi/fmi2_framework.c). The steps before it are all logged."""
    fmu_path("Leg")
    n, bad = 400, 300
    faults = []
    for engine in ("native", "python"):
        system, table = plant_with_table(bad, 1e300, n)
        out = tmp_path / f"{engine}.mcap"
        res = run(Algorithm(system, DT_NS, engine=engine), n, RunInfo("<t>", DT_NS, n * DT_NS),
                  [McapLogger(out)], table)
        faults.append(res)
        assert res.exit_code == 3 and res.steps == bad
        assert res.fault["component"] == "plant" and res.fault["step"] == bad
        assert res.fault["message"].startswith("plant: fmi2DoStep returned Error at "
                                               "t = 0.300000 s")
        with open(out, "rb") as f:
            topics = [ch.topic for _, ch, _ in make_reader(f).iter_messages()]
        assert topics.count("/plant") == bad + 1  # t0 and each completed step
    same_run(*faults)


def test_a_non_finite_torque_is_the_controllers_fault_on_both_paths(fmu_path):
    """Angles of 1e306 rad are finite, but times the LQR's gains (~1e4) the torque overflows."""
    fmu_path("Leg")
    n, bad = 100, 40
    results = []
    for engine in ("native", "python"):
        ctl = make_lqr(ControllerContext("controller", 1e-3, {}, "<t>",
                                         {"theta1o": math.pi / 2}), {})
        plant = FmuComponent("plant", ROOT / "build" / "fmus" / "Leg.fmu")
        system = System([ctl, plant], ["controller.tau -> plant.tau_knee"],
                        ["controller.theta1", "controller.theta2", "plant.d1", "plant.d2"])
        table = np.tile([math.pi / 2, -0.0548, 0.0, 0.0], (n, 1))
        table[bad:, :2] = 1e306
        alg = Algorithm(system, DT_NS, engine=engine)
        with np.errstate(over="ignore"):  # numpy's overflow warning on the Python path
            results.append(run(alg, n, RunInfo("<t>", DT_NS, n * DT_NS), (), table))
    same_run(*results)
    f = results[0].fault
    assert (f["component"], f["step"]) == ("controller", bad)
    assert f["message"] == "controller: non-finite torque command at t = 0.040000 s"


def test_a_python_component_raising_inside_a_block(fmu_path):
    fmu_path("Leg")
    n = 200

    def ctl(t, u):
        if t >= 0.1235:
            raise RuntimeError("controller bug")
        return [1.3347]

    results = []
    for engine in ("native", "python"):
        c = FunctionComponent("ctl", ["y"], ["u"], ctl)
        plant = FmuComponent("plant", ROOT / "build" / "fmus" / "Leg.fmu")
        system = System([c, plant], ["plant.theta2 -> ctl.y", "ctl.u -> plant.tau_knee"],
                        ["plant.d1", "plant.d2"])
        results.append(run(Algorithm(system, DT_NS, engine=engine), n,
                           RunInfo("<t>", DT_NS, n * DT_NS), (), np.zeros((n, 2))))
    same_run(*results)
    f = results[0].fault
    assert (f["component"], f["step"]) == ("ctl", 124)
    assert f["message"] == "ctl: RuntimeError: controller bug"


def test_an_observer_failing_after_a_block_is_the_masters_fault_on_both_paths(fmu_path):
    """Not the fault of the Python component the compiled loop called last."""
    fmu_path("Leg")

    class Fails:
        def on_start(self, system, info, bus):
            pass

        def on_step(self, k, t_ns, bus):
            if k == 300:
                raise OSError("disk full")

        def on_event(self, event):
            pass

        def on_stop(self, summary):
            pass

    results = []
    for engine in ("native", "python"):
        c = FunctionComponent("ctl", ["y"], ["u"], lambda t, u: [1.3347])
        plant = FmuComponent("plant", ROOT / "build" / "fmus" / "Leg.fmu")
        system = System([c, plant], ["plant.theta2 -> ctl.y", "ctl.u -> plant.tau_knee"],
                        ["plant.d1", "plant.d2"])
        results.append(run(Algorithm(system, DT_NS, engine=engine), 1000,
                           RunInfo("<t>", DT_NS, 10**9), [Fails()], np.zeros((1000, 2))))
    a, b = (r.fault for r in results)
    assert a["component"] == b["component"] == "master"
    assert a["message"] == b["message"] and a["kind"] == b["kind"]
    # the run counts the steps every observer had when it failed: the Python path's step 300,
    # the compiled loop's block that held step 300 (steps 256-511) is counted out whole
    assert results[1].steps == 300 and results[0].steps == 256


# ------------------------------------------------------------------ observers, fallback
def test_an_observer_without_on_block_sees_every_step_as_on_the_python_path(fmu_path):
    fmu_path("Leg")

    class Trace:
        def __init__(self):
            self.rows = []

        def on_start(self, system, info, bus):
            pass

        def on_step(self, k, t_ns, bus):
            self.rows.append((k, t_ns, bus.copy()))

        def on_event(self, event):
            self.rows.append(("event", event.t_ns, event.kind))

        def on_stop(self, summary):
            pass

    traces = []
    for engine in ("native", "python"):
        sc = load_scenario(ROOT / "scenarios" / "leg_disturbance.toml",
                           ["run.stop_time=18.5", f"run.engine={engine}"])
        asm = assemble(sc)
        tr = Trace()
        run(asm.algorithm, sc.run.n_steps, asm.info, [tr], asm.externals, asm.edges)
        traces.append(tr.rows)
    a, b = traces
    assert len(a) == len(b) == 18_500 + 2
    assert [x[1:] for x in a if x[0] == "event"] == [(17 * 10**9, "disturbance_start"),
                                                    (18 * 10**9, "disturbance_end")]
    for x, y in zip(a, b):  # the pulse's edges land between the same steps
        assert x[:2] == y[:2]
        assert (x[2] == y[2]) if x[0] == "event" else np.array_equal(x[2], y[2], equal_nan=True)


def test_without_the_library_the_python_path_runs_after_one_warning(fmu_path, tmp_path,
                                                                    monkeypatch, caplog):
    fmu_path("Leg")
    bad = tmp_path / "broken.c"
    bad.write_text("this is not C\n")
    monkeypatch.setattr(native_build, "SOURCE", bad)
    monkeypatch.setattr(native_build, "LIBRARY", tmp_path / "lib" / "libtbnative.so")
    monkeypatch.setattr(native_build, "_tried", False)
    monkeypatch.setattr(native_build, "_lib", None)
    with caplog.at_level(logging.WARNING, logger="testbench.native"):
        _, a = leg_run("leg_settle", "native", ["run.stop_time=2"])
        _, b = leg_run("leg_settle", "native", ["run.stop_time=2"])
    warnings = [r for r in caplog.records if r.name == "testbench.native"]
    assert len(warnings) == 1
    assert "running on the Python path" in warnings[0].getMessage()
    assert "gcc failed" in warnings[0].getMessage()
    same_run(a, b)


def test_an_unknown_engine_is_bad_input(tmp_path):
    r = subprocess.run([sys.executable, "-m", "testbench.cli", "validate",
                        "scenarios/leg_settle.toml", "--set", 'run.engine="fast"'],
                       cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    assert "run.engine" in r.stderr and "'native', 'python'" in r.stderr
    assert "Traceback" not in r.stderr
