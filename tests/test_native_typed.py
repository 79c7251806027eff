"""The compiled loop over FMUs whose signals are not all Float64 (testbench/native.py tb_io).

The Modelica Reference FMU Feedthrough has one input and one output of each FMI type (FMI 2:
Real, Integer, Boolean, Enumeration; FMI 3: Float32, Float64, Int8 … UInt64, Boolean,
Enumeration) and copies each input to its output (its documentation, Reference-FMUs
Feedthrough/readme). Oracle: issue 17 asks for the same trajectory to the last bit on both
paths (``[run] engine = "python"``), so the comparisons are exact; the conversions the bus
needs (fmu_vars.TypedIO: Booleans as u != 0, integers rounded half to even, Float32 by the
cast) are checked against numpy's own, through the FMU's copy.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest
from mcap.reader import make_reader

from testbench import native_build
from testbench.algorithm import Algorithm
from testbench.fmu import FmuComponent
from testbench.log.mcap_log import McapLogger
from testbench.native import K_FMU2, K_FMU3, Engine
from testbench.observer import RunInfo
from testbench.runner import run
from testbench.system import System

from fmu_refs import ref_fmu

DT_NS = 1_000_000
N = 600

pytestmark = pytest.mark.skipif(native_build.library() is None,
                                reason="the compiled loop could not be built (gcc missing?)")


def table(inputs: tuple[str, ...]) -> np.ndarray:
    """Per step a value for each input that its type can hold: quarters for the integers
    (x.5 tests the rounding), 0.1 steps for Float32 (not representable), signed Booleans."""
    k = np.arange(N, dtype=np.float64)
    cols = []
    for name in inputs:
        if name.startswith("Boolean"):
            cols.append(k % 3 - 1.0)               # -1, 0, 1: true, false, true
        elif name.startswith("Enumeration"):
            cols.append(1.0 + k % 2)               # the enumeration's items 1 and 2
        elif name.startswith("UInt"):
            cols.append(k / 4.0)
        elif name.startswith("Int"):
            cols.append(k / 4.0 - 50.0)
        elif name.startswith("Float32"):
            cols.append(0.1 * k - 7.0)
        else:
            cols.append(np.sin(0.01 * k) * 1e3)
    return np.column_stack(cols)


def feedthrough_run(version: int, engine: str, log=None):
    c = FmuComponent("ft", ref_fmu(version, "Feedthrough"))
    system = System([c], externals=[f"ft.{x}" for x in c.inputs])
    res = run(Algorithm(system, DT_NS, engine=engine), N, RunInfo("<t>", DT_NS, N * DT_NS),
              [McapLogger(log)] if log else [], table(c.inputs))
    return c, res


@pytest.mark.parametrize("version", [2, 3])
def test_every_fmi_type_runs_to_the_same_bits_and_log_on_both_paths(version, tmp_path):
    logging.getLogger("testbench.fmu").setLevel(logging.ERROR)  # its String variables
    runs, logs = {}, {}
    for engine in ("native", "python"):
        out = tmp_path / f"{engine}.mcap"
        c, runs[engine] = feedthrough_run(version, engine, out)
        with open(out, "rb") as f:
            logs[engine] = [(ch.topic, m.log_time, m.data)
                            for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]
    a, b = runs["native"], runs["python"]
    assert a.outcome == b.outcome == "passed" and a.steps == b.steps == N
    ra, rb = a.recorder, b.recorder
    assert np.array_equal(ra.data[:ra._n], rb.data[:rb._n], equal_nan=True)
    assert logs["native"] == logs["python"] and len(logs["native"]) >= N

    # the compiled loop stepped it (not a Python call back)
    comp = FmuComponent("ft", ref_fmu(version, "Feedthrough"))
    alg = Algorithm(System([comp], externals=[f"ft.{x}" for x in comp.inputs]), DT_NS)
    bus = alg.system.new_bus()
    bus[alg.system.external_idx] = table(comp.inputs)[1]
    alg.start(bus)
    try:
        assert [n.kind for n in Engine(alg, bus).nodes] == [K_FMU2 if version == 2 else K_FMU3]
    finally:
        comp.close()

    # what the FMU copied back is each input as its type holds it
    u = table(c.inputs)
    for i, name in enumerate(c.inputs):
        if "discrete" in name:  # updated at events only: not a copy every step
            continue
        got = ra[f"ft.{name.replace('input', 'output')}"][1:]
        if name.startswith("Boolean"):
            want = (u[:, i] != 0).astype(float)
        elif name.startswith(("Int", "UInt", "Enumeration")):
            want = np.rint(u[:, i])
        elif name.startswith("Float32"):
            want = u[:, i].astype(np.float32).astype(np.float64)
        else:
            want = u[:, i]
        assert np.array_equal(got, want), name


@pytest.mark.parametrize("version", [2, 3])
def test_a_refused_integer_input_is_the_same_fault_on_both_paths(version, tmp_path):
    """Feedthrough's enumeration input has items 1 and 2 only: setting 0 is refused with
    Error by its set call (fmi2SetInteger / fmi3SetInt64, the group Enumeration belongs to:
    fmu_vars._FMI2/_FMI3). The fault names that call, the step and the time; the steps before
    it are logged."""
    logging.getLogger("testbench.fmu").setLevel(logging.CRITICAL)
    bad = 300
    faults = []
    for engine in ("native", "python"):
        c = FmuComponent("ft", ref_fmu(version, "Feedthrough"))
        system = System([c], externals=[f"ft.{x}" for x in c.inputs])
        u = table(c.inputs)
        u[bad:, c.inputs.index("Enumeration_input")] = 0.0
        out = tmp_path / f"{engine}.mcap"
        res = run(Algorithm(system, DT_NS, engine=engine), N,
                  RunInfo("<t>", DT_NS, N * DT_NS), [McapLogger(out)], u)
        faults.append(res.fault)
        assert res.exit_code == 3 and res.steps == bad
        with open(out, "rb") as f:
            topics = [ch.topic for _, ch, _ in make_reader(f).iter_messages()]
        assert topics.count("/ft") == bad + 1  # t0 and each completed step
    assert faults[0] == faults[1]
    fn = "fmi2SetInteger" if version == 2 else "fmi3SetInt64"
    assert faults[0]["component"] == "ft" and faults[0]["step"] == bad
    assert faults[0]["message"].startswith(f"ft: {fn} returned Error at t = 0.300000 s")


def test_the_ctypes_mirrors_have_the_c_structures_sizes():
    """tb_node, tb_engine, tb_io, tb_ss as compiled (sizeof, from the library itself)."""
    from testbench.native import layout

    compiled, mirrored = layout(native_build.library())
    assert compiled == mirrored
    assert all(n > 0 for n in compiled)


@pytest.mark.parametrize("version", [2, 3])
def test_a_chain_sharing_one_library_runs_to_the_same_bits_and_log(version, tmp_path):
    """bench/chain.py's chain, n = 4: Dahlquist -> Feedthrough -> Feedthrough -> Feedthrough,
    every signal on the bus, the three Feedthrough instances on one loaded library."""
    logging.getLogger("testbench.fmu").setLevel(logging.ERROR)
    ft_in, ft_out = "Float64_continuous_input", "Float64_continuous_output"
    runs, logs = {}, {}
    for engine in ("native", "python"):
        comps = [FmuComponent("c0", ref_fmu(version, "Dahlquist"))] + [
            FmuComponent(f"c{i}", ref_fmu(version, "Feedthrough")) for i in (1, 2, 3)]
        conns = ["c0.x -> c1." + ft_in] + [f"c{i}.{ft_out} -> c{i + 1}.{ft_in}"
                                           for i in (1, 2)]
        driven = {c.split(" -> ")[1] for c in conns}
        ext = [f"{c.name}.{x}" for c in comps for x in c.inputs
               if f"{c.name}.{x}" not in driven]
        names = [e.split(".", 1)[1] for e in ext]
        system = System(comps, conns, ext)
        out = tmp_path / f"{engine}.mcap"
        runs[engine] = run(Algorithm(system, DT_NS, engine=engine), N,
                           RunInfo("<t>", DT_NS, N * DT_NS), [McapLogger(out)], table(names))
        with open(out, "rb") as f:
            logs[engine] = [(ch.topic, m.log_time, m.data)
                            for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]
    a, b = runs["native"], runs["python"]
    assert a.outcome == b.outcome == "passed" and a.steps == N
    assert np.array_equal(a.recorder.data[:a.recorder._n], b.recorder.data[:b.recorder._n],
                          equal_nan=True)
    assert logs["native"] == logs["python"]
    # Dahlquist's x reached the end of the chain: c3's output is c0's x of the same step
    x, end = a.recorder["c0.x"], a.recorder[f"c3.{ft_out}"]
    assert np.array_equal(x[1:], end[1:]) and x[1] != x[-1]
