"""The general form (testbench/general.py): systems of third-party FMUs and Python controllers
from scenario files, run through ``testbench run`` as real subprocesses and read back from MCAP.

FMUs: the Modelica Reference FMUs in ../shared/fmus/fmi2 (and fmi3 for the step check); the
tests skip, saying so, when that folder is absent (a user's clone has none). Oracles:
``fmpy.simulate_fmu`` at the same communication step (the same FMU binary, the same fixed-step
solver inside: the results agree to rounding, so 1e-9 is generous and still far below any
wiring or timing error, which would show at the size of one step's change, ~1e-2), and the
closed loop's own recurrence, replayed here in Python.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from testbench.errors import InputError
from testbench.general import load_general
from testbench.log.logread import read_log

from fmu_refs import REFERENCE

ROOT = Path(__file__).resolve().parents[1]


REF = REFERENCE
FMI2 = REF / "fmi2"
needs_ref = pytest.mark.skipif(not (FMI2 / "VanDerPol.fmu").is_file(),
                               reason="the Reference FMUs (../shared/fmus/fmi2) are absent")


def _cli(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "testbench.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def _rel(fmu: Path, folder: Path) -> str:
    """The FMU's path relative to the scenario's folder, as a user writes it."""
    return os.path.relpath(fmu, folder)


def _write(tmp: Path, text: str, name: str = "system.toml") -> Path:
    p = tmp / name
    p.write_text(text)
    return p


def _fmpy(fmu: Path, step: float, stop: float, **start) -> np.ndarray:
    from fmpy import simulate_fmu

    return simulate_fmu(str(fmu), fmi_type="CoSimulation", start_values=start,
                        step_size=step, output_interval=step, stop_time=stop)


@needs_ref
def test_vanderpol_from_a_file_equals_fmpy(tmp_path):
    fmu = FMI2 / "VanDerPol.fmu"
    sc = _write(tmp_path, f"""
[run]
step = 0.01
stop_time = 5.0

[components.vdp]
fmu = "{_rel(fmu, tmp_path)}"
parameters = {{ mu = 2.0 }}
start = {{ x0 = 1.0 }}
""")
    out = tmp_path / "vdp.mcap"
    r = _cli("run", str(sc), "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["outcome"] == "passed" and report["steps"] == 500
    log = read_log(out)
    ref = _fmpy(fmu, 0.01, 5.0, mu=2.0, x0=1.0)
    t = log.channels["vdp"].t
    assert np.allclose(t, ref["time"], atol=1e-12, rtol=0)
    for name in ("x0", "x1"):
        assert np.max(np.abs(log[f"vdp.{name}"] - ref[name])) < 1e-9
    # mu = 2 changed the oscillation: the default (mu = 1) run differs by far more
    default = _fmpy(fmu, 0.01, 5.0, x0=1.0)
    assert np.max(np.abs(default["x0"] - ref["x0"])) > 0.1


@needs_ref
def test_dahlquist_into_feedthrough_from_a_file(tmp_path):
    dq, ft = FMI2 / "Dahlquist.fmu", FMI2 / "Feedthrough.fmu"
    sc = _write(tmp_path, f"""
[run]
step = 0.1
stop_time = 10.0

[components.dq]
fmu = "{_rel(dq, tmp_path)}"
parameters = {{ k = 0.5 }}

[components.ft]
fmu = "{_rel(ft, tmp_path)}"

[[connections]]
from = "dq.x"
to = "ft.Float64_continuous_input"
""")
    out = tmp_path / "dq.mcap"
    r = _cli("run", str(sc), "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    log = read_log(out)
    ref = _fmpy(dq, 0.1, 10.0, k=0.5)
    # Gauss-Seidel in file order: ft sees dq's output at t_{k+1} in the same step and passes
    # it through, so from t_1 on ft's output is dq's x at the same time
    assert np.max(np.abs(log["dq.x"] - ref["x"])) < 1e-9
    y = log["ft.Float64_continuous_output"]
    assert np.max(np.abs(y[1:] - ref["x"][1:])) < 1e-9
    # the undriven discrete input holds its start value (0) and so does its output
    assert np.all(log["ft.Float64_discrete_output"] == 0.0)


@needs_ref
def test_closed_loop_with_a_python_controller_from_a_file(tmp_path):
    ft = FMI2 / "Feedthrough.fmu"
    gain, ref_value, dt, stop = 4.0, 1.5, 0.01, 3.0
    sc = _write(tmp_path, f"""
[run]
step = {dt}
stop_time = {stop}

[components.ctl]
controller = "tests.general_ctl:make_integrator"
parameters = {{ gain = {gain}, ref = {ref_value} }}

[components.ft]
fmu = "{_rel(ft, tmp_path)}"

[[connections]]
from = "ctl.x"
to = "ft.Float64_continuous_input"

[[connections]]
from = "ft.Float64_continuous_output"
to = "ctl.y"

[[criteria]]
kind = "no_fault"
""")
    out = tmp_path / "loop.mcap"
    r = _cli("run", str(sc), "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    log = read_log(out)
    # the loop's recurrence (tests/general_ctl.py): at step k the controller outputs x_k,
    # reads y_k (the Feedthrough's output at t_k, i.e. x_{k-1}; 0 at t_0) and updates
    n = round(stop / dt)
    x, y, xs = 0.0, 0.0, [0.0]
    for _ in range(n):
        out_k = x
        x = x + dt * gain * (ref_value - y)
        y = out_k
        xs.append(out_k)
    assert np.max(np.abs(log["ft.Float64_continuous_output"] - np.array(xs))) < 1e-12
    # and the loop does what it is for: the output settles at the reference (the slowest
    # mode of z^2 - z + dt*gain decays as 0.96^k: below 1e-6 of the step after 3 s)
    assert abs(log["ft.Float64_continuous_output"][-1] - ref_value) < 1e-3


@needs_ref
def test_disturbance_and_start_drive_unconnected_inputs(tmp_path):
    ft = FMI2 / "Feedthrough.fmu"
    doc = {"run": {"step": 0.1, "stop_time": 2.0},
           "components": {"ft": {"fmu": str(ft), "start": {"Float64_discrete_input": 2.5}}},
           "disturbance": [{"input": "ft.Float64_continuous_input", "shape": "step",
                            "start": 1.0, "amplitude": 0.5}]}
    sc = load_general(doc, tmp_path, "mem.toml")
    from testbench.runner import run

    a = sc.assembly
    res = run(a.algorithm, sc.run.n_steps, a.info, [], a.externals, a.edges, a.evaluate)
    assert res.outcome == "passed"
    rec = res.recorder
    t = rec.t
    assert np.all(rec["ft.Float64_discrete_output"][1:] == 2.5)
    cont = rec["ft.Float64_continuous_output"]
    # step k applies the value at t_k; the output at t_{k+1} is that input
    assert np.all(cont[1:][t[:-1] < 1.0 - 1e-9] == 0.0)
    assert np.all(cont[1:][t[:-1] >= 1.0 - 1e-9] == 0.5)


# ------------------------------------------------------------------ bad input, one per class
def _problems(doc: dict, tmp_path: Path) -> list[str]:
    with pytest.raises(InputError) as e:
        load_general(doc, tmp_path, "bad.toml")
    return [str(p) for p in e.value.problems]


def _two_ft(**extra) -> dict:
    return {"run": {"step": 0.1, "stop_time": 1.0},
            "components": {"a": {"fmu": str(FMI2 / "Feedthrough.fmu")},
                           "b": {"fmu": str(FMI2 / "Feedthrough.fmu")}}, **extra}


@needs_ref
def test_unknown_component_and_variable_list_candidates(tmp_path):
    doc = _two_ft(connections=[{"from": "c.Float64_continuous_output",
                                "to": "b.Float64_continuous_input"},
                               {"from": "a.Float64_continous_output",
                                "to": "b.Float64_discrete_input"}])
    probs = _problems(doc, tmp_path)
    assert len(probs) == 2
    assert "connections[0].from" in probs[0] and "a, b" in probs[0] and "'c'" in probs[0]
    assert "connections[1].from" in probs[1] and "Float64_continuous_output" in probs[1]


@needs_ref
def test_a_component_that_cannot_be_built_is_reported_once(tmp_path):
    doc = _two_ft(connections=[{"from": "ctl.x", "to": "b.Float64_continuous_input"}])
    doc["components"]["ctl"] = {"controller": "tests.general_ctl:no_such_factory"}
    probs = _problems(doc, tmp_path)
    assert len(probs) == 1 and "components.ctl.controller" in probs[0]
    assert "no_such_factory" in probs[0]


@needs_ref
def test_input_driven_twice(tmp_path):
    doc = _two_ft(connections=[{"from": "a.Float64_continuous_output",
                                "to": "b.Float64_continuous_input"},
                               {"from": "a.Float64_discrete_output",
                                "to": "b.Float64_continuous_input"}])
    probs = _problems(doc, tmp_path)
    assert len(probs) == 1
    assert "connections[1].to" in probs[0] and "already driven by connections[0]" in probs[0]


@needs_ref
def test_output_used_as_input(tmp_path):
    doc = _two_ft(connections=[{"from": "a.Float64_continuous_output",
                                "to": "b.Float64_continuous_output"}])
    probs = _problems(doc, tmp_path)
    assert len(probs) == 1 and "connections[0].to" in probs[0] and "which is an output" in probs[0]


@needs_ref
def test_type_mismatch(tmp_path):
    doc = _two_ft(connections=[{"from": "a.Int32_output", "to": "b.Float64_continuous_input"}])
    probs = _problems(doc, tmp_path)
    assert len(probs) == 1 and "connections[0]" in probs[0]
    assert "Integer" in probs[0] and "types must agree" in probs[0]


@needs_ref
def test_unit_mismatch_unless_allowed(tmp_path):
    doc = {"run": {"step": 0.01, "stop_time": 1.0},
           "components": {"ball": {"fmu": str(FMI2 / "BouncingBall.fmu")},
                          "k": {"controller": "tests.general_ctl:make_gain"}},
           "connections": [{"from": "ball.h", "to": "k.y"}]}
    probs = _problems(doc, tmp_path)
    assert len(probs) == 1 and "connections[0]" in probs[0]
    assert "'m'" in probs[0] and "'rad'" in probs[0] and "allow_unit_mismatch" in probs[0]
    doc["connections"][0]["allow_unit_mismatch"] = True
    sc = load_general(doc, tmp_path, "ok.toml")
    assert [(w.source, w.target) for w in sc.wires] == [("ball.h", "k.y")]


def _edited(src: Path, dst: Path, edit) -> Path:
    """A copy of the FMU ``src`` whose modelDescription.xml is ``edit(xml bytes)``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = edit(data)
            zout.writestr(item, data)
    return dst


def _vdp_fixed_step(tmp_path: Path) -> Path:
    """VanDerPol.fmu with canHandleVariableCommunicationStepSize="false" (its XML edited)."""
    return _edited(FMI2 / "VanDerPol.fmu", tmp_path / "VanDerPolFixed.fmu",
                   lambda xml: xml.replace(b'canHandleVariableCommunicationStepSize="true"',
                                           b'canHandleVariableCommunicationStepSize="false"'))


@needs_ref
def test_a_step_the_fmu_cannot_take(tmp_path):
    fixed = _vdp_fixed_step(tmp_path)
    doc = {"run": {"step": 0.02, "stop_time": 1.0}, "components": {"v": {"fmu": str(fixed)}}}
    probs = _problems(doc, tmp_path)
    assert len(probs) == 1 and "components.v.step" in probs[0] and "0.01" in probs[0]
    doc["run"]["step"] = 0.01  # its default experiment's step: accepted
    load_general(doc, tmp_path, "ok.toml")
    ss = REF / "fmi3" / "StateSpace.fmu"  # FMI 3, fixedInternalStepSize = 1
    if ss.is_file():
        doc = {"run": {"step": 0.5, "stop_time": 2.0}, "components": {"s": {"fmu": str(ss)}}}
        probs = _problems(doc, tmp_path)
        assert any("components.s.step" in p and "fixedInternalStepSize" in p for p in probs)


@needs_ref
def test_feedthrough_cycle_under_gauss_seidel_is_named(tmp_path):
    doc = _two_ft(connections=[{"from": "a.Float64_continuous_output",
                                "to": "b.Float64_continuous_input"},
                               {"from": "b.Float64_continuous_output",
                                "to": "a.Float64_continuous_input"}])
    probs = _problems(doc, tmp_path)
    assert len(probs) == 1 and "bad.toml: connections:" in probs[0]
    for sig in ("a.Float64_continuous_output", "b.Float64_continuous_input",
                "b.Float64_continuous_output", "a.Float64_continuous_input"):
        assert sig in probs[0]
    doc["run"]["algorithm"] = "jacobi"  # every connection is a step late: no loop to break
    load_general(doc, tmp_path, "ok.toml")


@needs_ref
def test_all_problems_at_once_exit_2_from_the_cli(tmp_path):
    ft = FMI2 / "Feedthrough.fmu"
    sc = _write(tmp_path, f"""
[run]
step = 0.1
stop_time = 1.0

[components.a]
fmu = "{_rel(ft, tmp_path)}"
parameters = {{ nosuch = 1.0 }}

[components.b]
fmu = "missing.fmu"

[[connections]]
from = "a.Float64_continuous_output"
to = "a.Float64_continuous_output"
""")
    r = _cli("run", str(sc), "--json")
    assert r.returncode == 2
    report = json.loads(r.stdout)
    assert report["outcome"] == "bad_input"
    msg = report["message"]
    for part in ("components.a.parameters.nosuch", "components.b.fmu", "connections[0].to"):
        assert f"{sc}: {part}" in msg
    assert "Traceback" not in r.stderr


@needs_ref
def test_set_overrides_and_bad_fmus_in_a_general_file(tmp_path):
    doc = {"run": {"step": 0.01, "stop_time": 1.0},
           "components": {"vdp": {"fmu": str(FMI2 / "VanDerPol.fmu")}}}
    sc = load_general(doc, tmp_path, "s.toml", ["vdp.mu=3", "vdp.x0=0.5", "run.stop_time=2"])
    assert sc.components["vdp"]["parameters"] == {"mu": 3}
    assert sc.components["vdp"]["start"] == {"x0": 0.5}
    assert sc.run.n_steps == 200
    with pytest.raises(InputError) as e:
        load_general(doc, tmp_path, "s.toml", ["vdp.mu=true", "other.k=1"])
    got = [(p.file, p.field) for p in e.value.problems]
    assert ("--set", "components.vdp.parameters.mu") in got and ("--set", "other.k") in got
    not_fmu = tmp_path / "broken.fmu"
    not_fmu.write_bytes(b"PK not really")
    doc["components"]["bad"] = {"fmu": "broken.fmu"}
    doc["components"]["gone"] = {"fmu": "gone.fmu"}
    probs = _problems(doc, tmp_path)
    assert any("components.bad.fmu" in p and "modelDescription" in p for p in probs)
    assert any("components.gone.fmu" in p and "missing" in p for p in probs)


# ------------------------------------------------------------------ one FMU, info, expand
@needs_ref
def test_run_an_fmu_alone_with_its_default_experiment(tmp_path):
    fmu = FMI2 / "VanDerPol.fmu"
    out = tmp_path / "alone.mcap"
    r = _cli("run", str(fmu), "--out", str(out), "--set", "mu=2", "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    # the default experiment: stopTime 20, stepSize 1e-2
    assert report["steps"] == 2000 and report["sim_time_s"] == pytest.approx(20.0)
    log = read_log(out)
    ref = _fmpy(fmu, 0.01, 20.0, mu=2.0)
    for name in ("x0", "x1"):  # every output is logged
        assert np.max(np.abs(log[f"VanDerPol.{name}"] - ref[name])) < 1e-9
    r = _cli("run", str(fmu), "--out", str(out), "--stop-time", "1", "--step", "0.05",
             "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["steps"] == 20
    r = _cli("run", str(fmu), "--out", str(out), "--set", "nosuch=1", "--json")
    assert r.returncode == 2 and "nosuch" in json.loads(r.stdout)["message"]


@needs_ref
def test_info_lists_variables_and_what_the_master_does(tmp_path):
    r = _cli("info", str(FMI2 / "Feedthrough.fmu"), "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["fmi_version"] == "2.0" and d["kinds"] == ["CS", "ME"]
    assert d["default_experiment"]["stop_time"] == 2.0
    by = {v["name"]: v for v in d["variables"]}
    assert by["Float64_continuous_input"]["role"] == "bus input"
    assert by["Float64_continuous_output"]["role"] == "bus output"
    assert by["Float64_tunable_parameter"]["role"] == "parameter"
    assert by["String_input"]["type"] == "String"
    assert by["String_input"]["role"] == "skipped"
    assert "Float64_continuous_output" in d["master"]["outputs"]
    r = _cli("info", str(FMI2 / "BouncingBall.fmu"))
    assert r.returncode == 0 and "m/s" in r.stdout and "Default experiment" in r.stdout
    ss = REF / "fmi3" / "StateSpace.fmu"
    if ss.is_file():  # FMI 3 model descriptions are read too
        d = json.loads(_cli("info", str(ss), "--json").stdout)
        assert d["fmi_version"] == "3.0"
        assert {v["name"]: v["causality"] for v in d["variables"]}["y"] == "output"
    not_fmu = tmp_path / "x.fmu"
    not_fmu.write_bytes(b"not a zip")
    r = _cli("info", str(not_fmu), "--json")
    assert r.returncode == 2 and "x.fmu" in json.loads(r.stdout)["message"]
    assert "Traceback" not in r.stderr


@needs_ref
def test_a_model_exchange_only_fmu_runs_as_model_exchange(tmp_path):
    """An FMU without CoSimulation: `info` says the master integrates it (model exchange,
    RK4 inside the component), and `run` gives fmpy's model-exchange trajectory. Tolerance
    1e-4: fmpy's CVode runs at relative tolerance 1e-5 (its default in simulate_fmu), here
    set to 1e-8, against our RK4 at its default sub-steps (error O(h⁴), far below that on this
    |x| ≤ 2.1 oscillator over 5 s), so the bound is a loose one on both."""
    me = _edited(FMI2 / "VanDerPol.fmu", tmp_path / "VanDerPolME.fmu",
                 lambda xml: xml[:xml.index(b"<CoSimulation")]
                 + xml[xml.index(b"</CoSimulation>") + len(b"</CoSimulation>"):])
    d = json.loads(_cli("info", str(me), "--json").stdout)
    assert d["kinds"] == ["ME"] and d["master"]["runnable"] is True
    assert d["master"]["interface"] == "me"
    out = tmp_path / "me.mcap"
    r = _cli("run", str(me), "--json", "--out", str(out), "--stop-time", "5", "--step", "0.01")
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    import fmpy

    ref = fmpy.simulate_fmu(str(me), fmi_type="ModelExchange", stop_time=5.0,
                            output_interval=0.01, relative_tolerance=1e-8)
    log = read_log(out)
    t = log.channels[next(iter(log.channels))].t
    x0 = np.interp(t, ref["time"], ref["x0"])
    assert np.max(np.abs(log[f"{next(iter(log.channels))}.x0"] - x0)) < 1e-4


def test_docs_cli_md_holds_the_whole_shared_contract():
    shared = REF.parent / "CLI.md"
    if not shared.is_file():
        pytest.skip("../shared/CLI.md is absent (a user's clone): nothing to compare with")
    ours = (ROOT / "docs" / "CLI.md").read_text()
    missing = [line for line in shared.read_text().splitlines() if line and line not in ours]
    assert missing == []


def test_validate_expand_prints_the_leg_and_biped_in_the_general_form(fmu_path):
    fmu_path("Leg")
    r = _cli("validate", "--expand", "scenarios/leg_disturbance.toml",
             "scenarios/biped_walk.toml", "--json")
    assert r.returncode == 0, r.stderr
    ex, biped = (s["expanded"] for s in json.loads(r.stdout)["scenarios"])
    assert set(ex["components"]) == {"encoder", "controller", "plant"}
    assert ex["components"]["plant"]["fmu"].endswith("Leg.fmu")
    assert ex["components"]["controller"]["controller"] == "lqr"
    pairs = {(c["from"], c["to"]) for c in ex["connections"]}
    assert ("controller.tau", "plant.tau_knee") in pairs
    assert ("plant.theta2", "encoder.theta2") in pairs
    assert set(ex["external_inputs"]) == {"plant.d1", "plant.d2"}
    assert ex["components"]["controller"]["divider"] == 1  # lqr at the step rate (1 kHz)
    assert biped["components"]["plant"]["fmu"].endswith("Biped.fmu")
    assert biped["components"]["controller"]["controller"] == "hzd"
    assert {("controller.u1", "plant.u1"), ("plant.theta3", "controller.theta3")} <= {
        (c["from"], c["to"]) for c in biped["connections"]}


@needs_ref
def test_validate_expand_a_general_file(tmp_path):
    sc = _write(tmp_path, f"""
[components.vdp]
fmu = "{_rel(FMI2 / 'VanDerPol.fmu', tmp_path)}"
""")
    r = _cli("validate", "--expand", str(sc), "--json")
    assert r.returncode == 0, r.stderr
    ex = json.loads(r.stdout)["scenarios"][0]["expanded"]
    assert ex["components"]["vdp"]["outputs"] == ["x0", "x1"]
    assert ex["run"]["step"] == pytest.approx(0.01)  # the FMU's default experiment
    r = _cli("validate", "--expand", str(sc))
    assert r.returncode == 0 and "[components.vdp]" in r.stdout


def test_the_example_scenario_runs(tmp_path, fmu_path):
    fmu_path("Leg")  # scenarios/general_leg.toml names ../build/fmus/Leg.fmu
    out = tmp_path / "ex.mcap"
    r = _cli("run", "scenarios/general_leg.toml", "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["steps"] == 10000 and all(c["passed"] for c in report["criteria"])
    log = read_log(out)
    # the knee pulse (1 N.m on d2 from 2 s to 3 s) bent the knee: 1 N.m over kp = 40 N.m/rad
    # is 0.025 rad at rest, so around the pulse |theta2| reaches at least half of that
    t, th2, om2 = log.channels["plant"].t, log["plant.theta2"], log["plant.omega2"]
    assert np.max(np.abs(th2[(t > 2) & (t < 3.5)])) > 0.0125
    # the wiring and the divider: the PID steps at even k on the plant's state at t_k and
    # holds u = -(kp theta2 + kd omega2) (controllers/pid.py) until t_{k+2}
    u = log["ctl.u"]
    assert np.allclose(log.channels["ctl"].t, t)
    k = np.arange(0, len(t) - 2, 2)
    expected = -(40.0 * th2[k] + 4.0 * om2[k])
    assert np.max(np.abs(u[k + 1] - expected)) < 1e-12
    assert np.max(np.abs(u[k + 2] - expected)) < 1e-12
