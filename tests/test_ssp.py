"""SSP packages: ``testbench run SYSTEM.ssp``, ``testbench export-ssp``, and the exported package
in two other masters (libcosim through libcosimpy, ecos through ecospy).

FMUs: the Modelica Reference FMUs in ../shared/fmus/fmi2 (VanDerPol with its parameter ``mu``
bound, Dahlquist -> Feedthrough); every test that needs them skips, saying so, when the folder
is absent. Oracles:
- round trip: the same scenario run from its TOML file. Same FMU binaries, same parameter
  values, same integer-ns steps and order, so the trajectories are bit-identical (tolerance 0).
- other masters: each runs the same binaries with the same 0.1 s steps; they differ from ours
  only in how the step h reaches fmi2DoStep (ecos accumulates time as a double, libcosim and we
  count integer ns), which moves the FMUs' fixed-step Euler results by rounding: 1e-9.
  Their conventions differ in what a feedthrough output shows at t_k: libcosim reads outputs
  right after each step, before it passes values on, so Feedthrough shows its input of the
  step before — our Jacobi algorithm; ecos reads when asked, after the transfer — our
  Gauss-Seidel algorithm.
- VanDerPol with mu = 2 from the SSP's parameter set: fmpy.simulate_fmu with mu = 2, same
  step (1e-9, as in tests/test_general.py: same binary, same steps).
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
from testbench.log.logread import read_log
from testbench.ssp import read_ssp
from testbench.ssp_write import export_ssp

from fmu_refs import REFERENCE

ROOT = Path(__file__).resolve().parents[1]


FMI2 = REFERENCE / "fmi2"
needs_ref = pytest.mark.skipif(not (FMI2 / "VanDerPol.fmu").is_file(),
                               reason="the Reference FMUs (../shared/fmus/fmi2) are absent")
STEP, STOP = 0.1, 3.0
SIGNALS = ("vdp.x0", "vdp.x1", "dq.x", "ft.Float64_continuous_output",
           "ft.Float64_discrete_output")


def _cli(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "testbench.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=180, env=env)


def _system_toml(tmp: Path, algorithm: str = "gauss-seidel") -> Path:
    """VanDerPol (mu = 2) and Dahlquist (k = 2) into Feedthrough, paths relative to the file."""
    rel = os.path.relpath(FMI2, tmp)
    p = tmp / "system.toml"
    p.write_text(f"""
[run]
step = {STEP}
stop_time = {STOP}
algorithm = "{algorithm}"

[components.vdp]
fmu = "{rel}/VanDerPol.fmu"
parameters = {{ mu = 2.0 }}

[components.dq]
fmu = "{rel}/Dahlquist.fmu"
parameters = {{ k = 2.0 }}

[components.ft]
fmu = "{rel}/Feedthrough.fmu"
parameters = {{ Float64_tunable_parameter = 0.5 }}

[[connections]]
from = "dq.x"
to = "ft.Float64_continuous_input"

[[connections]]
from = "vdp.x0"
to = "ft.Float64_discrete_input"
""")
    return p


def _rows(log_path: Path) -> np.ndarray:
    log = read_log(log_path)
    return np.column_stack([log.channels["vdp"].t, *(log[s] for s in SIGNALS)])


def _run(path: Path, *sets: str) -> np.ndarray:
    """Run a scenario (TOML or SSP) in this process as ``testbench run`` does: rows
    [t, *SIGNALS] from t = 0."""
    from testbench.runner import run
    from testbench.scenario import load_scenario
    from testbench.ssp import load_ssp

    sc = load_ssp(path, sets) if path.suffix == ".ssp" else \
        load_scenario(path, sets, general=True)
    a = sc.assembly
    res = run(a.algorithm, sc.run.n_steps, a.info, (), a.externals, a.edges, a.evaluate)
    assert res.outcome == "passed", res.fault
    return np.column_stack([res.recorder.t, *(res.recorder[s] for s in SIGNALS)])


# ---------------------------------------------------------------- round trip (item 4)
def _check_trajectory(ssp_rows: np.ndarray, toml_rows: np.ndarray) -> None:
    assert ssp_rows.shape == toml_rows.shape == (round(STOP / STEP) + 1, 1 + len(SIGNALS))
    np.testing.assert_array_equal(ssp_rows, toml_rows)  # bit-identical, see the docstring
    # the bound parameter took effect: VanDerPol with mu = 2 as fmpy runs it
    from fmpy import simulate_fmu

    ref = simulate_fmu(str(FMI2 / "VanDerPol.fmu"), fmi_type="CoSimulation", step_size=STEP,
                       output_interval=STEP, stop_time=STOP, start_values={"mu": 2.0})
    np.testing.assert_allclose(ssp_rows[:, 1], ref["x0"], rtol=0, atol=1e-9)
    mu1 = simulate_fmu(str(FMI2 / "VanDerPol.fmu"), fmi_type="CoSimulation", step_size=STEP,
                       output_interval=STEP, stop_time=STOP)
    assert np.abs(mu1["x1"] - ssp_rows[:, 2]).max() > 1e-2  # mu = 1 would differ


@needs_ref
def test_toml_export_run_gives_the_toml_trajectory_through_the_cli(tmp_path):
    toml = _system_toml(tmp_path)
    ssp = tmp_path / "system.ssp"
    r = _cli("export-ssp", str(toml), str(ssp))
    assert r.returncode == 0, r.stderr
    rows = {}
    for name, src in (("toml", toml), ("ssp", ssp)):
        r = _cli("run", str(src), "--out", str(tmp_path / f"{name}.mcap"), "--json")
        report = json.loads(r.stdout)
        assert r.returncode == 0 and report["outcome"] == "passed", r.stderr
        assert report["steps"] == round(STOP / STEP)
        rows[name] = _rows(tmp_path / f"{name}.mcap")
    _check_trajectory(rows["ssp"], rows["toml"])


@needs_ref
def test_round_trip_keeps_jacobi_and_inline_parameters(tmp_path):
    toml = _system_toml(tmp_path, "jacobi")
    ssp = tmp_path / "system.ssp"
    export_ssp(toml, ssp, inline=True)
    with zipfile.ZipFile(ssp) as zf:
        assert not [n for n in zf.namelist() if n.endswith(".ssv")]
    assert read_ssp(ssp).data["run"]["algorithm"] == "jacobi"
    ssp_rows, toml_rows = _run(ssp), _run(toml)
    _check_trajectory(ssp_rows, toml_rows)
    gs = _run(toml, 'run.algorithm="gauss-seidel"')  # the algorithm mattered here
    assert np.abs(gs[:, 4] - toml_rows[:, 4]).max() > 1e-2


@needs_ref
def test_exported_package_reads_back_as_the_general_form(tmp_path):
    toml = _system_toml(tmp_path)
    ssp = tmp_path / "system.ssp"
    assert export_ssp(toml, ssp) == []
    with zipfile.ZipFile(ssp) as zf:
        names = sorted(zf.namelist())
        ssd = zf.read("SystemStructure.ssd").decode()
        ssv = zf.read("resources/vdp.ssv").decode()
    assert names == ["SystemStructure.ssd", "resources/Dahlquist.fmu",
                     "resources/Feedthrough.fmu", "resources/VanDerPol.fmu",
                     "resources/dq.ssv", "resources/ft.ssv", "resources/vdp.ssv"]
    assert 'version="1.0"' in ssd and 'baseStepSize="0.1"' in ssd
    assert 'name="initialValues"' in ssv and '<ssv:Real value="2.0"' in ssv
    system = read_ssp(ssp)
    assert system.version == "1.0" and system.warnings == []
    assert system.data == {
        "run": {"name": "system", "step": STEP, "stop_time": STOP, "algorithm": "gauss-seidel"},
        "components": {
            "vdp": {"fmu": "resources/VanDerPol.fmu", "parameters": {"mu": 2.0}},
            "dq": {"fmu": "resources/Dahlquist.fmu", "parameters": {"k": 2.0}},
            "ft": {"fmu": "resources/Feedthrough.fmu",
                   "parameters": {"Float64_tunable_parameter": 0.5}}},
        "connections": [{"from": "dq.x", "to": "ft.Float64_continuous_input"},
                        {"from": "vdp.x0", "to": "ft.Float64_discrete_input"}]}
    assert (system.base / "resources" / "VanDerPol.fmu").is_file()


def test_export_refuses_a_python_controller(tmp_path):
    p = tmp_path / "ctl.toml"
    p.write_text('[run]\nstep = 0.1\nstop_time = 1.0\n[components.ctl]\ncontroller = "x:y"\n')
    r = _cli("export-ssp", str(p), str(tmp_path / "out.ssp"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f"{p}: components.ctl: expected an FMU component" in r.stderr
    assert not (tmp_path / "out.ssp").exists()


# ---------------------------------------------------------------- other masters (item 3)
def _ours(ssp: Path, algorithm: str) -> np.ndarray:
    return _run(ssp, f'run.algorithm="{algorithm}"')[1:]  # others report after each step


@needs_ref
@pytest.mark.parametrize("inline", [False, True], ids=["ssv-files", "inline"])
def test_libcosim_runs_the_exported_ssp_like_testbench(tmp_path, inline):
    pytest.importorskip("libcosimpy", reason="libcosimpy cannot be imported")
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    ssp = tmp_path / "system.ssp"
    export_ssp(_system_toml(tmp_path), ssp, inline=inline)
    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_ssp_file(str(ssp))  # step and parameters from the package
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    index = {i.name.decode(): i.index for i in ex.slave_infos()}
    assert sorted(index) == ["dq", "ft", "vdp"]
    refs = {n: {v.name.decode(): v.reference for v in ex.slave_variables(i)}
            for n, i in index.items()}
    rows = []
    for k in range(1, round(STOP / STEP) + 1):
        assert ex.step(1), f"libcosim step {k} failed"
        row = [ex.status().current_time * 1e-9]
        for s in SIGNALS:
            comp, var = s.split(".")
            row += obs.last_real_values(index[comp], [refs[comp][var]])
        rows.append(row)
    theirs = np.array(rows)
    ours = _ours(ssp, "jacobi")
    np.testing.assert_allclose(theirs[:, 0], ours[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(theirs[:, 1:], ours[:, 1:], rtol=0, atol=1e-9)
    assert np.ptp(theirs[:, 1]) > 0.1 and np.ptp(theirs[:, 3]) > 0.1  # it moved


_ECOS = r"""
import json, sys
from ecospy import EcosSimulation
ssp, n, signals = sys.argv[1], int(sys.argv[2]), sys.argv[3].split(",")
sim = EcosSimulation(ssp_path=ssp, step_size=float(sys.argv[4]))
sim.init(parameter_set="initialValues")
rows = []
for _ in range(n):
    sim.step()
    rows.append([sim.get_time()] + [sim.get_real(s.replace(".", "::", 1)) for s in signals])
sim.terminate()
print(json.dumps(rows))
"""


def _tbb_dir() -> Path | None:
    """The folder of the PyPI ``tbb`` package's libtbb.so.12 (ecospy's import needs it)."""
    for folder in (Path(sys.prefix) / "lib", Path(sys.base_prefix) / "lib"):
        if any(folder.glob("libtbb.so*")):
            return folder
    return None


@needs_ref
@pytest.mark.parametrize("inline", [False, True], ids=["ssv-files", "inline"])
def test_ecospy_runs_the_exported_ssp_like_testbench(tmp_path, inline):
    import importlib.util

    if importlib.util.find_spec("ecospy") is None:
        pytest.skip("ecospy is not installed (pip install -e '.[test]')")
    tbb = _tbb_dir()
    if tbb is None:
        pytest.skip("libtbb from the PyPI tbb package not found (pip install tbb)")
    ssp = tmp_path / "system.ssp"
    export_ssp(_system_toml(tmp_path), ssp, inline=inline)
    env = {**os.environ, "LD_LIBRARY_PATH": os.pathsep.join(
        filter(None, [str(tbb), os.environ.get("LD_LIBRARY_PATH")]))}
    r = subprocess.run([sys.executable, "-c", _ECOS, str(ssp), str(round(STOP / STEP)),
                        ",".join(SIGNALS), str(STEP)], capture_output=True, text=True,
                       timeout=120, env=env)
    assert r.returncode == 0, r.stderr
    theirs = np.array(json.loads(r.stdout.strip().splitlines()[-1]))
    ours = _ours(ssp, "gauss-seidel")
    np.testing.assert_allclose(theirs[:, 0], ours[:, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(theirs[:, 1:], ours[:, 1:], rtol=0, atol=1e-9)
    assert np.ptp(theirs[:, 1]) > 0.1 and np.ptp(theirs[:, 3]) > 0.1  # it moved


# ---------------------------------------------------------------- reading SSPs of other tools
NS = ('xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
      'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
      'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"')
SSV = ('<?xml version="1.0" encoding="UTF-8"?>\n<ssv:ParameterSet ' + NS + ' version="{v}" '
       'name="{name}"><ssv:Parameters>{params}</ssv:Parameters></ssv:ParameterSet>\n')


def _ssd(body: str, version: str = "2.0", experiment: str = "") -> str:
    return (f'<?xml version="1.0" encoding="UTF-8"?>\n<ssd:SystemStructureDescription {NS} '
            f'version="{version}" name="sys">\n<ssd:System name="sys">\n{body}\n</ssd:System>\n'
            f'{experiment}\n</ssd:SystemStructureDescription>\n')


def _package(tmp: Path, ssd: str, extra: dict[str, str] | None = None,
             fmus: tuple[str, ...] = ("VanDerPol", "Dahlquist", "Feedthrough"),
             name: str = "sys.ssp") -> Path:
    p = tmp / name
    with zipfile.ZipFile(p, "w") as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        for f in fmus:
            zf.write(FMI2 / f"{f}.fmu", f"resources/{f}.fmu")
        for entry, text in (extra or {}).items():
            zf.writestr(entry, text)
    return p


def _real(name: str, value: float, typ: str = "Float64") -> str:
    return f'<ssv:Parameter name="{name}"><ssv:{typ} value="{value}"/></ssv:Parameter>'


COMPONENTS = """
<ssd:Elements>
  <ssd:Component name="vdp" source="resources/VanDerPol.fmu" implementation="CoSimulation">
    <ssd:Connectors>
      <ssd:Connector name="x0" kind="output"><ssc:Float64/>
        <ssd:ConnectorGeometry x="1" y="0.5"/></ssd:Connector>
    </ssd:Connectors>
    <ssd:ElementGeometry x1="0" y1="0" x2="10" y2="10"/>
    <ssd:ParameterBindings>
      <ssd:ParameterBinding source="resources/a.ssv"/>
      <ssd:ParameterBinding source="resources/b.ssv"/>
    </ssd:ParameterBindings>
  </ssd:Component>
  <ssd:Component name="dq" type="application/x-fmu-sharedlibrary"
                 source="resources/Dahlquist.fmu">
    <ssd:Connectors><ssd:Connector name="x" kind="output"><ssc:Real unit="m"/></ssd:Connector>
    </ssd:Connectors>
  </ssd:Component>
  <ssd:Component name="ft" source="resources/Feedthrough.fmu">
    <ssd:Connectors>
      <ssd:Connector name="Float64_continuous_input" kind="input"><ssc:Float64/></ssd:Connector>
      <ssd:Connector name="Float64_discrete_input" kind="input"/>
    </ssd:Connectors>
    <ssd:Annotations><ssc:Annotation type="com.example.tool"><x xmlns="urn:x"/></ssc:Annotation>
    </ssd:Annotations>
  </ssd:Component>
</ssd:Elements>"""
CONNECTIONS = """
<ssd:Connections>
  <ssd:Connection startElement="ft" startConnector="Float64_continuous_input"
                  endElement="dq" endConnector="x" suppressUnitConversion="true">
    <ssd:ConnectionGeometry pointsX="1 2" pointsY="3 4"/></ssd:Connection>
  <ssd:Connection startElement="vdp" startConnector="x0" endElement="ft"
                  endConnector="Float64_discrete_input"/>
</ssd:Connections>"""
SYSTEM_BINDING = f"""
<ssd:ParameterBindings><ssd:ParameterBinding prefix="dq.">
  <ssd:ParameterValues><ssv:ParameterSet version="2.0" name="sys">
    <ssv:Parameters>{_real("k", 3.0)}{_real("nothing", 1.0)}</ssv:Parameters>
  </ssv:ParameterSet></ssd:ParameterValues>
</ssd:ParameterBinding>
<ssd:ParameterBinding><ssd:ParameterValues><ssv:ParameterSet version="2.0" name="sys">
  <ssv:Parameters>{_real("vdp.x0", 1.25)}</ssv:Parameters></ssv:ParameterSet>
</ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>"""
EXPERIMENT = """<ssd:DefaultExperiment startTime="0.0" stopTime="2.5"><ssd:Annotations>
<ssc:Annotation type="com.opensimulationplatform">
  <osp:Algorithm xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations">
    <osp:FixedStepAlgorithm baseStepSize="0.05"/></osp:Algorithm></ssc:Annotation>
</ssd:Annotations></ssd:DefaultExperiment>"""


def _third_party(tmp: Path, body: str | None = None, **kw) -> Path:
    ssvs = {"resources/a.ssv": SSV.format(v="2.0", name="a", params=_real("mu", 1.5) +
                                          _real("x0", 1.0)),
            "resources/b.ssv": SSV.format(v="1.0", name="b", params=_real("mu", 2.5, "Real"))}
    ssd = _ssd(COMPONENTS + CONNECTIONS + SYSTEM_BINDING if body is None else body,
               experiment=EXPERIMENT, **kw)
    return _package(tmp, ssd, ssvs)


@needs_ref
def test_reads_an_ssp_2_0_written_by_another_tool(tmp_path):
    """Connection direction from the connector kinds (the first one starts at an input),
    later bindings win over earlier, system bindings (with prefix) over component ones, the
    step from the OSP annotation; geometry and foreign annotations are ignored."""
    system = read_ssp(_third_party(tmp_path))
    assert system.version == "2.0"
    assert system.data == {
        "run": {"name": "sys", "step": 0.05, "stop_time": 2.5},
        "components": {
            "vdp": {"fmu": "resources/VanDerPol.fmu", "parameters": {"mu": 2.5},
                    "start": {"x0": 1.25}},  # a.ssv's 1.0, overridden by the system's
            "dq": {"fmu": "resources/Dahlquist.fmu", "parameters": {"k": 3.0}},
            "ft": {"fmu": "resources/Feedthrough.fmu"}},
        "connections": [{"from": "dq.x", "to": "ft.Float64_continuous_input",
                         "allow_unit_mismatch": True},
                        {"from": "vdp.x0", "to": "ft.Float64_discrete_input"}]}
    assert any("'dq.nothing' names no component variable" in w for w in system.warnings)
    from testbench.ssp import load_ssp

    sc = load_ssp(tmp_path / "sys.ssp", warn=lambda _: None)  # the general form accepts it
    assert sc.run.n_steps == 50 and len(sc.wires) == 2


def _typed(tmp: Path, enum_item: str) -> Path:
    params = ('<ssv:Parameter name="Enumeration_input"><ssv:Enumeration value="{e}"/>'
              '</ssv:Parameter><ssv:Parameter name="Boolean_input"><ssv:Boolean value="true"/>'
              '</ssv:Parameter><ssv:Parameter name="Int32_input"><ssv:Int32 value="7"/>'
              '</ssv:Parameter><ssv:Parameter name="String_input"><ssv:String value="hi"/>'
              '</ssv:Parameter>').format(e=enum_item)
    body = ('<ssd:Elements><ssd:Component name="ft" source="resources/Feedthrough.fmu">'
            '<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>'
            f'<ssv:ParameterSet version="2.0" name="p"><ssv:Parameters>{params}'
            '</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding>'
            '</ssd:ParameterBindings></ssd:Component></ssd:Elements>')
    return _package(tmp, _ssd(body), fmus=("Feedthrough",), name=f"{enum_item}.ssp")


@needs_ref
def test_typed_values_take_the_fmu_variable_types(tmp_path):
    """SSV types map onto the FMU's: an Enumeration by item name ("Option 2" is 2 in
    Feedthrough's type Option), Boolean, Int32 and String as themselves."""
    data = read_ssp(_typed(tmp_path, "Option 2")).data
    assert data["components"]["ft"]["start"] == {"Enumeration_input": 2, "Boolean_input": True,
                                                 "Int32_input": 7, "String_input": "hi"}
    text = _problems(_typed(tmp_path, "Option 9"))
    assert "ssv:Parameter (name='Enumeration_input'): expected an item of Option: " \
           "'Option 1', 'Option 2' for ft.Enumeration_input (Enumeration), got 'Option 9'" in text


@needs_ref
def test_reads_an_unpacked_folder_and_its_ssd(tmp_path):
    pkg = _third_party(tmp_path)
    folder = tmp_path / "unpacked"
    with zipfile.ZipFile(pkg) as zf:
        zf.extractall(folder)
    want = read_ssp(pkg).data
    assert read_ssp(folder).data == want
    assert read_ssp(folder / "SystemStructure.ssd").data == want


# ---------------------------------------------------------------- bad input
def _line(text: str, needle: str) -> int:
    """The 1-based line of ``needle`` in ``text`` (where the parser reports an element)."""
    return text[:text.index(needle)].count("\n") + 1


def _problems(path: Path) -> str:
    with pytest.raises(InputError) as e:
        read_ssp(path)
    return str(e.value)


def test_not_a_zip_and_no_ssd(tmp_path):
    bad = tmp_path / "bad.ssp"
    bad.write_text("hello")
    assert _problems(bad) == (f"{bad}: expected an SSP package (a ZIP archive holding "
                              "SystemStructure.ssd), got a file that is not a ZIP archive")
    empty = tmp_path / "empty.ssp"
    with zipfile.ZipFile(empty, "w") as zf:
        zf.writestr("Other.ssd", "<x/>")
    assert f"{empty}: SystemStructure.ssd: expected an entry named SystemStructure.ssd at " \
           "the root of the package, got none (entries: Other.ssd)" == _problems(empty)
    assert "no such file" in _problems(tmp_path / "missing.ssp")


def test_zip_slip_is_refused_and_nothing_lands_outside(tmp_path):
    pkg = _package(tmp_path, _ssd(""), {"../escaped.txt": "x", "/abs.txt": "y"}, fmus=())
    text = _problems(pkg)
    assert "entry '../escaped.txt': expected a relative name inside the package, got '..'" \
        in text and "entry '/abs.txt'" in text
    assert not (tmp_path.parent / "escaped.txt").exists()


def test_malformed_xml_and_entities_name_the_line(tmp_path):
    ssd = _ssd(COMPONENTS).replace("</ssd:Elements>", "</ssd:Element>")
    pkg = _package(tmp_path, ssd, fmus=())
    line = _line(ssd, "</ssd:Element>")
    assert _problems(pkg) == (f"{pkg}/SystemStructure.ssd: line {line}: expected a "
                              "well-formed SSD (XML), got malformed XML (mismatched tag)")
    bomb = '<?xml version="1.0"?>\n<!DOCTYPE x [<!ENTITY a "aaaa">]>\n<x>&a;</x>\n'
    pkg = _package(tmp_path, bomb, fmus=(), name="bomb.ssp")
    assert "line 2: expected a well-formed SSD (XML), got a document type declaration" \
        in _problems(pkg)


@needs_ref
def test_unknown_connector_and_element_name_the_connection(tmp_path):
    body = COMPONENTS + CONNECTIONS.replace('endConnector="x"', 'endConnector="y"').replace(
        'startElement="vdp"', 'startElement="vanderpol"')
    text = _problems(_third_party(tmp_path, body))
    ssd = f"{tmp_path / 'sys.ssp'}/SystemStructure.ssd"
    line = _line(_ssd(body), '<ssd:Connection startElement="ft"')
    assert f"{ssd}: line {line} ssd:Connection (endElement='dq', endConnector='y'): expected " \
           "a connector of dq (x), got unknown connector 'y'" in text
    assert "(startElement='vanderpol', startConnector='x0'): expected an element of the " \
           "system (dq, ft, vdp), got unknown element 'vanderpol'" in text  # both at once


@needs_ref
@pytest.mark.parametrize("snippet,where,expected", [
    ('<ssd:Connection startElement="dq" startConnector="x" endElement="ft" '
     'endConnector="Float64_continuous_input"><ssc:LinearTransformation factor="2"/>'
     '</ssd:Connection>', "ssc:LinearTransformation", "a connection without transformation"),
    ('<ssd:Connection startElement="dq" startConnector="x" endElement="ft" '
     'endConnector="Float64_continuous_input" startIndices="1"/>', "ssd:Connection",
     "a connection of whole scalar connectors"),
], ids=["transformation", "indices"])
def test_unsupported_connection_features(tmp_path, snippet, where, expected):
    body = COMPONENTS + f"<ssd:Connections>{snippet}</ssd:Connections>"
    text = _problems(_third_party(tmp_path, body))
    assert f"{where}" in text and f"expected {expected}" in text


@needs_ref
@pytest.mark.parametrize("snippet,element", [
    ('<ssd:System name="inner"/>', "ssd:System"),
    ('<ssd:SignalDictionaryReference name="d" dictionary="bus"/>',
     "ssd:SignalDictionaryReference"),
    ('<ssd:Component name="m" type="text/x-modelica" source="a.mo"/>', "ssd:Component"),
    ('<ssd:Component name="e" source="../../outside.fmu"/>', "ssd:Component"),
    ('<ssd:Component name="f" source="file:///etc/passwd"/>', "ssd:Component"),
    ('<ssd:Component name="g" source="resources/VanDerPol.fmu"><ssd:ParameterBindings>'
     '<ssd:ParameterBinding source="resources/a.ssv"><ssd:ParameterMapping/>'
     '</ssd:ParameterBinding></ssd:ParameterBindings></ssd:Component>', "ssd:ParameterMapping"),
    ('<ssd:Frobnicate/>', "ssd:Frobnicate"),
], ids=["nested-system", "signal-dictionary", "modelica", "dotdot", "absolute", "mapping",
        "unknown"])
def test_unsupported_or_unsafe_elements_are_refused(tmp_path, snippet, element):
    body = COMPONENTS.replace("</ssd:Elements>", snippet + "</ssd:Elements>")
    text = _problems(_third_party(tmp_path, body))
    assert "SystemStructure.ssd: line " in text and element in text, text


@needs_ref
def test_connector_must_be_a_variable_of_its_fmu(tmp_path):
    body = COMPONENTS.replace('name="x" kind="output"', 'name="xx" kind="output"').replace(
        'name="x0" kind="output"', 'name="x0" kind="input"')
    text = _problems(_third_party(tmp_path, body))
    assert "component 'dq', connector 'xx'): expected a variable of resources/Dahlquist.fmu, " \
           "got no such variable" in text
    assert "connector 'x0'): expected kind 'output' (the causality of x0 in " \
           "resources/VanDerPol.fmu), got 'input'" in text


@needs_ref
@pytest.mark.parametrize("case", ["not-zip", "unknown-connector"])
def test_cli_bad_ssp_exits_2_naming_file_and_element(tmp_path, case):
    if case == "not-zip":
        pkg = tmp_path / "sys.ssp"
        pkg.write_text("not a zip")
        needle = "got a file that is not a ZIP archive"
    else:
        body = COMPONENTS + CONNECTIONS.replace('endConnector="x"', 'endConnector="y"')
        pkg = _third_party(tmp_path, body)
        line = _line(_ssd(body), '<ssd:Connection startElement="ft"')
        needle = f"SystemStructure.ssd: line {line} ssd:Connection (endElement='dq', " \
                 "endConnector='y'): expected a connector of dq (x)"
    r = _cli("run", str(pkg), "--json")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert needle in r.stderr and str(pkg) in r.stderr
    report = json.loads(r.stdout)
    assert report["outcome"] == "bad_input" and needle in report["message"]
