"""build/fmus/Leg.fmu against its oracles, through fmpy (the real FMU, loaded from its zip).

Oracles: ``derive.numeric_rhs`` / ``derive.com_x`` (the sympy derivation, lambdified) integrated
by scipy DOP853 at rtol = atol = 1e-12, and the committed ``plant_models/leg/reference.csv``
(written from that same oracle by ``python -m plant_models.build --reference``).
Tolerance 1e-6 rad (rad/s, m): the FMU integrates with RK4 at 1e-4 s, whose global error over
5 s is far below that; the oracle's own error is ~1e-10.
"""

from __future__ import annotations

import dataclasses
import subprocess
import zipfile

import fmpy
import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Model, FMU2Slave, calloc, fmi2CallbackAllocateMemoryTYPE,
                       fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE, fmi2Real, free)
from fmpy.validation import validate_fmu

from plant_models.build import fmi_include_dir
from plant_models.leg import derive
from plant_models.leg.fmu_spec import LEG, REFERENCE, STATES, THETA1_EQ, THETA2_EQ, solve_reference

OUTPUTS = (*STATES, "com_x")
VR = {v.name: vr for vr, v in enumerate(LEG.variables)}
TOL = 1e-6  # rad, rad/s, m: see module docstring


@pytest.fixture(scope="module")
def leg(fmu_path):
    return fmu_path("Leg")


@pytest.fixture(scope="module")
def oracle() -> np.ndarray:
    """Rows [t, theta1, theta2, omega1, omega2, com_x] every 10 ms over 5 s (DOP853, 1e-12)."""
    return solve_reference(REFERENCE)


def simulate_cs(path, start_values: dict, stop_time: float, step: float = 1e-3,
                every: int = 10) -> np.ndarray:
    """fmpy's own CS loop at `step`; rows [t, *OUTPUTS] every `every` steps."""
    res = fmpy.simulate_fmu(str(path), fmi_type="CoSimulation", stop_time=stop_time,
                            output_interval=step, start_values=start_values, output=list(OUTPUTS))
    rows = np.column_stack([res[c] for c in ("time", *OUTPUTS)])
    return rows[::every]


class Captured:
    """fmpy callbacks whose logger keeps the FMU's messages (status, text)."""

    def __init__(self):
        self.messages: list[tuple[int, str]] = []
        self.callbacks = fmi2CallbackFunctions()
        # the ctypes wrappers must outlive the FMU instance: keep them on self
        self._log = fmi2CallbackLoggerTYPE(
            lambda env, name, status, cat, msg: self.messages.append((status, msg.decode())))
        self._alloc = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._free = fmi2CallbackFreeMemoryTYPE(free)
        self.callbacks.logger = self._log
        self.callbacks.allocateMemory = self._alloc
        self.callbacks.freeMemory = self._free

    def text(self) -> str:
        return "\n".join(m for _, m in self.messages)


def open_instance(path, cls, log: Captured, params: dict | None = None):
    md = read_model_description(str(path))
    fmu = cls(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier="Leg",
              instanceName="leg")
    fmu.instantiate(callbacks=log.callbacks)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    for name, value in (params or {}).items():
        fmu.setReal([VR[name]], [value])
    return fmu


# ---------------------------------------------------------------- the package itself


def test_validate_fmu_finds_no_problems(leg):
    assert validate_fmu(str(leg)) == []


def test_fmu_has_both_interfaces_units_and_descriptions(leg):
    md = read_model_description(str(leg))
    assert md.coSimulation.modelIdentifier == md.modelExchange.modelIdentifier == "Leg"
    assert md.coSimulation.canGetAndSetFMUstate is False
    assert md.numberOfContinuousStates == 4
    assert [d.variable.derivative.name for d in md.derivatives] == list(STATES)
    missing = [v.name for v in md.modelVariables if not v.unit or not v.description]
    assert missing == []
    params = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
    assert set(derive.PARAM_NAMES) <= set(params)
    assert all(v.variability == "fixed" and v.initial == "exact" for v in params.values())
    # default posture is the equilibrium derive.equilibrium gives for theta1o = pi/2
    assert float(params["theta2_0"].start) == THETA2_EQ


def test_fmu_carries_sources_that_rebuild_it(leg, tmp_path):
    with zipfile.ZipFile(leg) as zf:
        names = set(zf.namelist())
        zf.extractall(tmp_path)
    for f in ("fmi2_framework.c", "fmi2_modelexchange.c", "fmi2_refused.c", "framework.h", "model.h", "model.c", "leg_generated.h", "model_vars.h",
              "fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"):
        assert f"sources/{f}" in names
    assert "binaries/linux64/Leg.so" in names
    # the shipped sources alone (no include path into the repo or fmpy) must compile
    src = tmp_path / "sources"
    out = tmp_path / "rebuilt.so"
    proc = subprocess.run(["gcc", "-shared", "-fPIC", "-O2", "-I", str(src), "-o", str(out),
                           *map(str, sorted(src.glob("*.c"))), "-lm"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert (fmi_include_dir() / "fmi2Functions.h").read_bytes() == (src / "fmi2Functions.h").read_bytes()


# ---------------------------------------------------------------- dynamics


def test_cs_matches_solve_ivp(leg, oracle):
    rows = simulate_cs(leg, REFERENCE.start_values, REFERENCE.stop_time)
    assert rows.shape == oracle.shape
    np.testing.assert_allclose(rows[:, 0], oracle[:, 0], rtol=0, atol=1e-12)
    err = np.abs(rows[:, 1:] - oracle[:, 1:]).max(axis=0)
    assert err.max() < TOL, dict(zip(OUTPUTS, err))
    # the case must actually move: a comparison of two resting legs would prove nothing
    assert np.ptp(rows[:, 1]) > 1.0


def test_cs_matches_reference_csv(leg):
    path = LEG.folder / LEG.reference_csv
    ref = np.loadtxt(path, delimiter=",", skiprows=1)
    with open(path) as f:
        assert f.readline().strip().split(",") == ["time", *OUTPUTS]
    assert ref.shape == (501, 6) and ref[-1, 0] == pytest.approx(5.0)
    rows = simulate_cs(leg, REFERENCE.start_values, REFERENCE.stop_time)
    err = np.abs(rows[:, 1:] - ref[:, 1:]).max()
    assert err < TOL


def test_me_derivatives_equal_numeric_rhs(leg):
    """fmi2GetDerivatives at random states and inputs == numeric_rhs to 1e-9 relative
    (both evaluate the same sympy expressions in double precision; ~1e-15 expected)."""
    log = Captured()
    me = open_instance(leg, FMU2Model, log)
    me.exitInitializationMode()
    me.newDiscreteStates()
    me.enterContinuousTimeMode()
    f = derive.numeric_rhs()
    rng = np.random.default_rng(20240611)
    try:
        for _ in range(8):
            x = np.array([rng.uniform(0, np.pi), rng.uniform(-1.5, 1.5), *rng.normal(0, 3, 2)])
            u = rng.normal(0, 20, 3)
            me.setReal([VR[k] for k in ("tau_knee", "d1", "d2")], list(u))
            me.setContinuousStates((fmi2Real * 4)(*x), 4)
            dx = (fmi2Real * 4)()
            me.getDerivatives(dx, 4)
            np.testing.assert_allclose(np.array(dx), f(0.0, x, u), rtol=1e-9, atol=1e-12)
            # the der(...) variables and com_x read through fmi2GetReal agree too
            ders = me.getReal([VR[f"der({s})"] for s in STATES])
            np.testing.assert_allclose(ders, np.array(dx), rtol=1e-15, atol=0)
            assert me.getReal([VR["com_x"]])[0] == pytest.approx(derive.com_x(x), rel=1e-9)
    finally:
        me.terminate()
        me.freeInstance()


def test_parameter_override_follows_numeric_rhs(leg):
    """M1 +20 %: the FMU follows numeric_rhs({'M1': ...}) to 1e-6 over 2 s, and leaves the
    default-parameter trajectory by far more than that (so the override took effect)."""
    m1 = derive.PARAMS["M1"] * 1.2
    case = dataclasses.replace(REFERENCE, start_values={**REFERENCE.start_values, "M1": m1},
                               stop_time=2.0)
    expected = solve_reference(case)
    rows = simulate_cs(leg, case.start_values, case.stop_time)
    assert np.abs(rows[:, 1:] - expected[:, 1:]).max() < TOL
    default = simulate_cs(leg, REFERENCE.start_values, case.stop_time)
    assert np.abs(default[:, 1:] - rows[:, 1:]).max() > 1e3 * TOL


def test_outputs_in_initialization_mode_follow_parameters(leg):
    log = Captured()
    cs = open_instance(leg, FMU2Slave, log, {"theta1_0": 1.0, "theta2_0": 0.2})
    try:
        theta = cs.getReal([VR["theta1"], VR["theta2"]])
        assert theta == [1.0, 0.2]
        cs.exitInitializationMode()
        assert cs.getReal([VR["com_x"]])[0] == pytest.approx(derive.com_x([1.0, 0.2, 0, 0]),
                                                            rel=1e-12)
        cs.doStep(0.0, 1e-3)
        # fmi2Reset returns to the XML start values: the default (equilibrium) posture
        cs.reset()
        cs.setupExperiment(startTime=0.0)
        cs.enterInitializationMode()
        cs.exitInitializationMode()
        assert cs.getReal([VR["theta1"], VR["theta2"]]) == [THETA1_EQ, THETA2_EQ]
    finally:
        cs.freeInstance()


# ---------------------------------------------------------------- faults are errors, not crashes


def test_nan_input_is_an_fmi_error_with_message(leg):
    log = Captured()
    cs = open_instance(leg, FMU2Slave, log)
    cs.exitInitializationMode()
    try:
        cs.doStep(0.0, 1e-3)
        good = cs.getReal([VR[s] for s in STATES])
        cs.setReal([VR["tau_knee"]], [float("nan")])
        with pytest.raises(FMICallException, match="fmi2DoStep"):
            cs.doStep(1e-3, 1e-3)
        assert "non-finite state" in log.text()
        # the last finite state is kept and still readable (for the fault report)
        assert cs.getReal([VR[s] for s in STATES]) == good
        # an errored instance refuses to step on
        with pytest.raises(FMICallException):
            cs.doStep(2e-3, 1e-3)
    finally:
        cs.freeInstance()


def test_huge_internal_step_diverges_into_an_fmi_error(leg):
    """internal_step = h = 10 s: RK4 on a pendulum at 10 s steps blows up within a few steps."""
    log = Captured()
    cs = open_instance(leg, FMU2Slave, log, {"internal_step": 10.0, "omega1_0": 3.0})
    cs.exitInitializationMode()
    try:
        with pytest.raises(FMICallException):
            for k in range(50):
                cs.doStep(10.0 * k, 10.0)
        assert "non-finite state" in log.text()
    finally:
        cs.freeInstance()


@pytest.mark.parametrize("name, value", [("internal_step", 0.0), ("M2", -1.0), ("g", float("inf"))])
def test_bad_parameter_refused_at_initialization(leg, name, value):
    log = Captured()
    cs = open_instance(leg, FMU2Slave, log, {name: value})
    try:
        with pytest.raises(FMICallException, match="fmi2ExitInitializationMode"):
            cs.exitInitializationMode()
        assert f"parameter {name} =" in log.text()
    finally:
        cs.freeInstance()


def test_refused_calls_are_errors_with_messages(leg):
    log = Captured()
    cs = open_instance(leg, FMU2Slave, log)
    cs.exitInitializationMode()
    try:
        with pytest.raises(FMICallException, match="fmi2GetFMUstate"):
            cs.getFMUstate()
        with pytest.raises(FMICallException, match="fmi2SetReal"):
            cs.setReal([VR["M1"]], [1.0])  # fixed parameter after initialization
        with pytest.raises(FMICallException, match="fmi2SetReal"):
            cs.setReal([VR["theta1"]], [1.0])  # an output
        with pytest.raises(FMICallException, match="fmi2GetReal"):
            cs.getReal([len(LEG.variables)])  # no such value reference
        text = log.text()
        assert "canGetAndSetFMUstate=false" in text and "fixed parameter" in text
        cs.doStep(0.0, 1e-3)  # none of the refusals broke the instance
    finally:
        cs.freeInstance()
