"""build/fmus/Biped.fmu against its oracle, through fmpy.

Oracle: ``derive.rhs`` integrated by scipy DOP853 at rtol = atol = 1e-12 with terminal events
at θ1 = θ1d (scipy locates the root on the dense output to ~1e-15 s), ``derive.impact`` at
each event (``fmu_spec.simulate_oracle``), and the committed reference.csv written from it.
Tolerances: 1e-8 rad, rad/s on the states (the FMU's RK4 at 1e-4 s is ~2e-11 off over the two
impacts), 1e-9 s on impact times (the issue's requirement; ~1e-13 measured).
"""

from __future__ import annotations

import math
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

from plant_models.biped import derive
from plant_models.biped.fmu_spec import (BIPED, IMPACT_OUTPUTS, REFERENCE, STATES, X0,
                                         simulate_oracle)

COLS = STATES + IMPACT_OUTPUTS
VR = {v.name: vr for vr, v in enumerate(BIPED.variables)}
TOL = 1e-8


@pytest.fixture(scope="module")
def biped(fmu_path):
    return fmu_path("Biped")


def simulate_cs(path, start_values, stop_time, step=1e-3, every=5):
    res = fmpy.simulate_fmu(str(path), fmi_type="CoSimulation", stop_time=stop_time,
                            output_interval=step, start_values=start_values, output=list(COLS))
    return np.column_stack([res[c] for c in ("time", *COLS)])[::every]


class Log:
    def __init__(self):
        self.messages: list[str] = []
        self.callbacks = fmi2CallbackFunctions()
        self._refs = (fmi2CallbackLoggerTYPE(lambda e, n, s, c, msg: self.messages.append(msg.decode())),
                      fmi2CallbackAllocateMemoryTYPE(calloc), fmi2CallbackFreeMemoryTYPE(free))
        self.callbacks.logger, self.callbacks.allocateMemory, self.callbacks.freeMemory = self._refs


def open_instance(path, cls, log, params=None):
    md = read_model_description(str(path))
    fmu = cls(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier="Biped",
              instanceName="biped")
    fmu.instantiate(callbacks=log.callbacks)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    for k, v in (params or {}).items():
        fmu.setReal([VR[k]], [v])
    return fmu


def test_validate_fmu_finds_no_problems(biped):
    assert validate_fmu(str(biped)) == []


def test_interface(biped):
    md = read_model_description(str(biped))
    assert md.numberOfEventIndicators == 1 and md.numberOfContinuousStates == 6
    names = {v.name: v for v in md.modelVariables}
    for k in (*derive.PARAM_NAMES, "theta1d"):
        assert names[k].causality == "parameter"
    assert {n for n, v in names.items() if v.causality == "input"} == {"u1", "u2"}
    assert {n for n, v in names.items() if v.causality == "output"} == set(COLS)
    with zipfile.ZipFile(biped) as zf:
        assert {"sources/model.c", "sources/biped_generated.h"} <= set(zf.namelist())


def test_cs_matches_oracle_over_two_impacts(biped):
    ref = np.loadtxt(BIPED.folder / BIPED.reference_csv, delimiter=",", skiprows=1)
    rows = simulate_cs(biped, REFERENCE.start_values, REFERENCE.stop_time)
    assert rows.shape == ref.shape == (241, 12)
    assert ref[-1, 7] == 2  # the reference really has two impacts
    err = np.abs(rows[:, 1:] - ref[:, 1:]).max(axis=0)
    assert err[:6].max() < TOL, dict(zip(COLS, err))
    assert err[7] < 1e-9  # t_impact, s
    assert err[6:].max() < 1e-8


@pytest.mark.parametrize("step", [1e-3, 7e-3])
def test_impact_located_inside_the_step_to_1e_9_s(biped, step):
    """Whatever the communication step, the recorded impact time equals the oracle's event
    time (not the next sample) and ω1⁻ is the value at that instant."""
    _, impacts = simulate_oracle(X0, (-40.0, 0.0), 0.95, np.array([0.95]))
    res = fmpy.simulate_fmu(str(biped), fmi_type="CoSimulation", stop_time=0.95,
                            output_interval=step, start_values=REFERENCE.start_values,
                            output=list(COLS))
    assert res["impacts"][-1] == 1
    assert abs(res["t_impact"][-1] - impacts[0]["t"]) < 1e-9
    assert res["omega1_minus"][-1] == pytest.approx(impacts[0]["x_minus"][3], abs=1e-8)
    f = impacts[0]["F"]
    assert res["force_ratio"][-1] == pytest.approx(abs(f[0] / f[1]), abs=1e-8)
    assert res["swing_foot_vz"][-1] == pytest.approx(impacts[0]["foot_v"][1], abs=1e-8)
    # just after the impact the legs are swapped: θ1 restarts from the old swing angle θ2⁻
    k = np.searchsorted(res["time"], impacts[0]["t"])
    assert res["theta1"][k - 1] < math.pi / 8
    assert res["theta1"][k] == pytest.approx(impacts[0]["x_minus"][1], abs=0.05)


def test_me_event_indicator_derivatives_and_impact(biped):
    log = Log()
    me = open_instance(biped, FMU2Model, log)
    me.exitInitializationMode()
    me.newDiscreteStates()
    me.enterContinuousTimeMode()
    try:
        x = derive.sigma(1.5, math.pi / 8, math.pi / 6)
        x[0] -= 1e-3
        me.setReal([VR["u1"], VR["u2"]], [3.0, -2.0])
        me.setContinuousStates((fmi2Real * 6)(*x), 6)
        dx = (fmi2Real * 6)()
        me.getDerivatives(dx, 6)
        np.testing.assert_allclose(np.array(dx), derive.rhs(x, (3.0, -2.0)), rtol=1e-10, atol=1e-12)
        z = (fmi2Real * 1)()
        me.getEventIndicators(z, 1)
        assert z[0] == pytest.approx(-1e-3, abs=1e-15)
        # at the guard, an event applies the impact map and swaps the legs
        x[0] += 1e-3
        me.setContinuousStates((fmi2Real * 6)(*x), 6)
        me.enterEventMode()
        info = me.newDiscreteStates()
        assert info[3]  # valuesOfContinuousStatesChanged
        xs = (fmi2Real * 6)()
        me.getContinuousStates(xs, 6)
        np.testing.assert_allclose(np.array(xs), derive.impact(x)["x_plus"], rtol=1e-12, atol=1e-12)
        assert me.getReal([VR["impacts"]]) == [1.0]
    finally:
        me.terminate()
        me.freeInstance()


@pytest.mark.parametrize("name, value", [("theta1d", 2.0), ("theta1d", 0.0), ("MT", -1.0)])
def test_bad_parameter_refused(biped, name, value):
    log = Log()
    cs = open_instance(biped, FMU2Slave, log, {name: value})
    try:
        with pytest.raises(FMICallException, match="fmi2ExitInitializationMode"):
            cs.exitInitializationMode()
        assert any(f"parameter {name} =" in m for m in log.messages)
    finally:
        cs.freeInstance()
