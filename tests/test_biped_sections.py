"""The biped's sections [walk], [poincare], [optimize] through the loader's fields checker
(rigs/biped/sections.py), and the generic run metadata both rigs share (testbench/assembly.py).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from testbench.errors import InputError
from testbench.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
WALK = ROOT / "scenarios" / "biped_walk.toml"
POINCARE = ROOT / "scenarios" / "biped_poincare.toml"


def _bad_copy(tmp_path: Path) -> Path:
    """biped_walk.toml with one bad value in [run] and in each biped section."""
    text = WALK.read_text()
    text = text.replace("omega_start = 1.9 ", "omega_start = -1 ")
    text = text.replace("steps = 20 ", "steps = 2.5 ")
    text = text.replace("step = 0.0002 ", "step = -1 ")
    text += ('\n[poincare]\npoints = 1\nnope = 3\n\n[optimize]\nstart = "paper"\n'
             "a0 = [1, 2]\nmaxiter = inf\n")
    p = tmp_path / "bad_biped.toml"
    p.write_text(text)
    return p


def test_every_section_problem_is_reported_at_once_naming_file_and_field(tmp_path):
    path = _bad_copy(tmp_path)
    with pytest.raises(InputError) as e:
        load_scenario(path)
    got = {(p.file, p.field) for p in e.value.problems}
    want = {"run.step", "walk.omega_start", "walk.steps", "poincare.points", "poincare.nope",
            "optimize.start", "optimize.a0", "optimize.maxiter"}
    assert {(str(path), f) for f in want} <= got, got


def test_the_cli_exits_2_with_every_problem(tmp_path):
    path = _bad_copy(tmp_path)
    r = subprocess.run([sys.executable, "-m", "testbench.cli", "validate", str(path), "--json"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    for f in ("walk.steps", "poincare.points", "optimize.a0"):
        assert f"{path}: {f}: expected" in r.stdout + r.stderr


def test_whole_numbers_written_as_floats_are_still_accepted():
    sc = load_scenario(POINCARE, ["poincare.points=20.0", "optimize.maxiter=3.0"])
    assert sc.poincare["points"] == 20 and isinstance(sc.poincare["points"], int)
    assert sc.optimize["maxiter"] == 3 and isinstance(sc.optimize["maxiter"], int)
    sc = load_scenario(WALK, ["walk.steps=4.0"])
    assert sc.walk["steps"] == 4 and isinstance(sc.walk["steps"], int)


def test_the_sections_hold_only_the_keys_given_and_their_users_add_the_defaults():
    from rigs.biped.assemble import Walk, load_walk
    from rigs.biped.optimize_gait import load

    sc = load_scenario(WALK, ["walk.tol=0.03"])
    assert sc.walk == {"omega_start": 1.9, "theta3_offset": 0.05, "steps": 20, "tol": 0.03,
                       "bracket": (1.4, 1.8)}
    assert load_walk(sc) == Walk(1.9, 0.05, 20, 0.03, (1.4, 1.8))
    setup, opts = load(str(POINCARE), [])
    assert (setup.points, setup.omega_min, setup.omega_max) == (61, 1.0, 2.2)
    assert (opts.mu, opts.maxiter, opts.ftol) == (0.7, 100, 1e-6)  # ftol: the default


def test_a_poincare_flag_is_checked_and_named(capsys):
    from testbench.cli import main

    assert main(["poincare", str(POINCARE), "--json", "--points", "1"]) == 2
    msg = json.loads(capsys.readouterr().out)["message"]
    assert "--points: poincare.points: expected a whole number >= 2, got 1" in msg


def test_the_run_metadata_is_the_masters_plus_each_rigs_own():
    from rigs.biped.assemble import assemble_biped
    from rigs.leg.assemble import assemble
    from testbench.assembly import run_metadata

    leg = load_scenario(ROOT / "scenarios" / "leg_settle.toml")
    biped = load_scenario(WALK)
    md_leg, md_biped = assemble(leg).info.metadata, assemble_biped(biped).info.metadata
    for sc, md in ((leg, md_leg), (biped, md_biped)):
        generic = run_metadata(sc, None)
        generic.pop("plant.fmu_guid")  # "" without a plant; the FMU's guid in the run
        assert {k: md[k] for k in generic} == generic
        assert md["plant.fmu_guid"].startswith("{")
    assert {"equilibrium.theta1o", "equilibrium.theta2o", "equilibrium.teq"} <= set(md_leg)
    assert not any(k.startswith("equilibrium.") for k in md_biped)
    assert md_biped["walk.steps"] == "20" and md_biped["scenario.name"] == "biped_walk"
