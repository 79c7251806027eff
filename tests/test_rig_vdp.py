"""A third rig added without touching testbench/ (issue 14 §2): tests/rigs_vdp, the Van der
Pol oscillator (Reference FMU VanDerPol.fmu, FMI 2) with a Python controller, a section
``[vdp]`` of its own and a criterion of its own, named by import path in ``[run] rig`` and
run end to end through the CLI in a subprocess (real FMU, real MCAP log read back).

Oracle: the Van der Pol limit cycle's amplitude, 2.0086 at mu = 1 (tending to 2 as mu -> 0;
Strogatz, Nonlinear Dynamics and Chaos, §7.6). The Reference FMU integrates with its own
fixed-step explicit Euler, which adds O(h) to the amplitude (2.028 at h = 1 ms here): the
rig's default tolerance 0.05 covers that and is far below the amplitude; 0.001 is below the
error, so with it the criterion fails.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from fmu_refs import ref_fmu

from testbench.log.logread import read_log

ROOT = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent


def _scenario(tmp_path: Path, extra: str = "") -> Path:
    fmu = ref_fmu(2, "VanDerPol")
    p = tmp_path / "vdp.toml"
    p.write_text(f"""
[run]
rig = "rigs_vdp:RIG"
name = "vdp"
plant = "fmu:{fmu}"
step = 0.001
stop_time = 30.0

[controller]
type = "rigs_vdp:make_radius"

[vdp]
mu = 1.0
{extra}
[[criteria]]
kind = "no_fault"
""")
    return p


def _cli(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE), str(ROOT)])}
    return subprocess.run([sys.executable, "-m", "testbench.cli", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)


def test_the_vdp_rig_runs_end_to_end_through_the_cli(tmp_path):
    sc = _scenario(tmp_path)
    out = tmp_path / "vdp.mcap"
    r = _cli("run", str(sc), "--json", "--out", str(out))
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    crit = {c["name"]: c for c in rep["criteria"]}
    assert crit["no_fault"]["passed"]
    amp = crit["limit_cycle_amplitude"]
    assert amp["passed"] and abs(amp["value"] - 2.0086) < 0.05  # §7.6 plus Euler's O(h)
    log = read_log(out)
    r_ctl = log["controller.r"]  # the Python controller's output, logged on its channel
    assert len(r_ctl) == rep["steps"] + 1 and max(r_ctl) > 2.0


def test_its_section_is_checked_and_its_criterion_can_fail(tmp_path):
    r = _cli("run", str(_scenario(tmp_path, "tol = 0.001\n")), "--json",
             "--out", str(tmp_path / "x.mcap"))
    assert r.returncode == 1, r.stderr  # 2.0086 is not within 2 ± 0.001
    r = _cli("validate", str(_scenario(tmp_path)), "--set", "vdp.muu=2")
    assert r.returncode == 2
    assert "vdp.muu: expected one of the keys mu, amplitude, tol, window_s, got 'muu'" in r.stderr
    assert "Traceback" not in r.stderr


def test_validate_expand_prints_the_rigs_system(tmp_path):
    r = _cli("validate", "--expand", "--json", str(_scenario(tmp_path)))
    assert r.returncode == 0, r.stderr
    exp = json.loads(r.stdout)["scenarios"][0]["expanded"]
    assert exp["components"]["plant"]["fmu"].endswith("VanDerPol.fmu")
    assert exp["components"]["plant"]["parameters"]["mu"] == 1.0
    assert {(c["from"], c["to"]) for c in exp["connections"]} == {
        ("plant.x0", "controller.x0"), ("plant.x1", "controller.x1")}


def test_an_unknown_rig_is_bad_input_naming_the_field(tmp_path):
    sc = _scenario(tmp_path)
    r = _cli("validate", str(sc), "--set", 'run.rig="rigs_vdp:NOPE"')
    assert r.returncode == 2 and "run.rig: expected a registered rig ['biped', 'leg'] or " \
        "'module:object', got 'rigs_vdp:NOPE' (AttributeError" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
