"""Values an FMU cannot take are bad input, known before the first step (issue 18, section 2,
"an unusable FMU ... and an invalid parameter value"): exit 2 naming the file and the field,
never a component fault at run time, never a traceback. The class, for any FMU run through
the general form (``testbench run MODEL.fmu`` or a [components] scenario):

* a value outside the model description's min/max (checked before; kept here as the
  neighbour of the new cases);
* a float value with no declared bound whose square is not a finite double (|x| > 1.34e154,
  sqrt of DBL_MAX: the first product the model forms overflows; testbench/fmu_vars.py);
  NaN and ±inf;
* a value the FMU itself refuses when it is instantiated or initialised (our Biped.fmu
  checks theta1d in (0, pi/2) and its masses > 0 in fmi2ExitInitializationMode,
  plant_models/biped/model.c): the FMU's own message, the file and the value named.

Real subprocesses of the CLI, the Modelica Reference VanDerPol and BouncingBall FMUs (skipped
with the reason when absent) and our Biped.fmu.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fmu_refs import ref_fmu

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "testbench.cli"]


def run_fmu(fmu: Path, tmp_path: Path, *sets: str) -> tuple[int, dict, str]:
    argv = [*CLI, "run", str(fmu), "--json", "--stop-time", "0.05", "--out",
            str(tmp_path / "r.mcap")]
    for s in sets:
        argv += ["--set", s]
    r = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert "Traceback" not in r.stderr, r.stderr
    return r.returncode, json.loads(r.stdout), r.stderr


def said(doc: dict) -> str:
    """Every message of a --json report: a bad_input envelope's, or its fault's."""
    return " ".join([doc.get("message") or "", (doc.get("fault") or {}).get("message") or ""])


@pytest.mark.parametrize("fmi", [2, 3])
@pytest.mark.parametrize("key, value, field, expected", [
    ("mu", "1e300", "components.VanDerPol.parameters.mu", "±1.34e+154"),
    ("mu", "-1e200", "components.VanDerPol.parameters.mu", "±1.34e+154"),
    ("x0", "1e300", "components.VanDerPol.start.x0", "±1.34e+154"),
    ("mu", "nan", "components.VanDerPol.parameters.mu", "value for mu"),
    ("x1", "-inf", "components.VanDerPol.start.x1", "value for x1"),
])
def test_an_absurd_value_without_declared_bounds(fmi, key, value, field, expected, tmp_path):
    code, doc, err = run_fmu(ref_fmu(fmi, "VanDerPol"), tmp_path, f"{key}={value}")
    assert code == 2 and doc["outcome"] == "bad_input", err
    assert field in doc["message"] and expected in doc["message"], doc["message"]
    assert not (tmp_path / "r.mcap").exists()  # refused before a log was opened


def test_a_large_finite_value_inside_the_bound_still_runs(tmp_path):
    """mu = 1e3: stiff, but every product finite over 0.05 s: a run, not bad input."""
    code, doc, err = run_fmu(ref_fmu(2, "VanDerPol"), tmp_path, "mu=1e3")
    assert doc["outcome"] != "bad_input", err


def test_a_value_outside_min_max(tmp_path):
    code, doc, err = run_fmu(ref_fmu(2, "BouncingBall"), tmp_path, "e=2")
    assert code == 2 and "components.BouncingBall.parameters.e" in doc["message"]
    assert "[0.5, 1]" in doc["message"]


@pytest.mark.parametrize("key, value", [("theta1d", "2.0"), ("m", "-1"), ("MT", "0")])
def test_a_value_the_fmu_refuses_at_initialisation(key, value, tmp_path, fmu_path):
    biped = fmu_path("Biped")
    code, doc, err = run_fmu(biped, tmp_path, f"{key}={value}")
    assert code == 2 and doc["outcome"] == "bad_input" and doc["exit_code"] == 2, err
    text = said(doc)
    assert str(biped) in text and f"Biped.{key}" in text, text  # the file, the value
    assert f"parameter {key} =" in text  # the FMU's own reason
    assert doc["steps"] == 0
    human = subprocess.run([*CLI, "run", str(biped), "--stop-time", "0.05", "--set",
                            f"{key}={value}", "--out", str(tmp_path / "h.mcap")], cwd=ROOT,
                           capture_output=True, text=True, timeout=300)
    assert human.returncode == 2 and "Traceback" not in human.stderr
    assert any(line.startswith("error: ") and f"Biped.{key}" in line
               for line in human.stderr.splitlines()), human.stderr
    assert "None" not in human.stderr
