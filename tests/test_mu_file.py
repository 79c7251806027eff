"""controllers/mu.py's ``load`` on bad controller files: exit 2 naming the file and the field.

Each case starts from the committed design (whatever its order: dimensions come from the file)
and breaks one thing; the oracle is the field path and the exit code in testbench/errors.py.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from controllers import mu
from testbench.cli import main
from testbench.errors import EXIT_BAD_INPUT, InputError


def _doc():
    return json.loads(mu.DEFAULT_FILE.read_text())


def _write(tmp_path, doc, name="k.json"):
    p = tmp_path / name
    p.write_text(json.dumps(doc))  # json writes NaN for float("nan"): the loader must catch it
    return p


def _n():
    return len(_doc()["controller"]["A"])


def _case(name):
    doc = _doc()
    c, n = doc["controller"], len(doc["controller"]["A"])
    if name == "B_three_columns":
        c["B"] = [[0.0, 0.0, 0.0]] * n
        return doc, [r"controller\.B: expected a \d+×2 matrix"]
    if name == "C_one_short":
        c["C"] = [[0.0] * (n - 1)]
        return doc, [rf"controller\.C: expected a 1×{n} matrix"]
    if name == "A_not_square":
        c["A"] = [row[:-1] for row in c["A"]]
        return doc, [r"controller\.A: expected a square matrix"]
    if name == "D_two_rows":
        c["D"] = [[0.0, 0.0], [0.0, 0.0]]
        return doc, [r"controller\.D: expected a 1×2 matrix"]
    if name == "nan_in_A":
        c["A"][0][0] = float("nan")
        return doc, [r"controller\.A: expected finite numbers"]
    if name == "inf_in_D":
        c["D"][0][1] = float("inf")
        return doc, [r"controller\.D: expected finite numbers"]
    if name == "text_in_B":
        c["B"][0][0] = "x"
        return doc, [r"controller\.B: expected a matrix of numbers"]
    if name == "missing_C":
        del c["C"]
        return doc, [r"controller\.C: expected a matrix of numbers, got missing"]
    if name == "missing_teq":
        del doc["equilibrium"]["teq"]
        return doc, [r"equilibrium\.teq: expected a finite number, got None"]
    if name == "missing_controller":
        del doc["controller"]
        return doc, [r"controller: expected a table \(JSON object\), got missing"]
    if name == "controller_is_a_list":
        doc["controller"] = []
        return doc, [r"controller: expected a table"]
    if name == "equilibrium_is_a_number":
        doc["equilibrium"] = 1.57
        return doc, [r"equilibrium: expected a table"]
    if name == "two_at_once":
        c["B"] = [[0.0]] * n
        doc["equilibrium"]["theta1o"] = "90"
        return doc, [r"controller\.B", r"equilibrium\.theta1o"]
    if name == "plant_unknown_parameter":
        doc["plant"] = {"M1": 17.0, "M3": 1.0}
        return doc, [r"plant\.M3: expected one of L1, Lc1x"]
    if name == "plant_nan":
        doc["plant"] = {"M1": float("nan")}
        return doc, [r"plant\.M1: expected a finite number"]
    if name == "plant_is_a_list":
        doc["plant"] = [17.0]
        return doc, [r"plant: expected a table of the leg's physical parameters"]
    if name == "wrong_format":
        doc["format"] = "other"
        return doc, [r"format: expected 'leg-mu-controller'"]
    raise AssertionError(name)


CASES = ["B_three_columns", "C_one_short", "A_not_square", "D_two_rows", "nan_in_A",
         "inf_in_D", "text_in_B", "missing_C", "missing_teq", "missing_controller",
         "controller_is_a_list", "equilibrium_is_a_number", "two_at_once", "wrong_format",
         "plant_unknown_parameter", "plant_nan", "plant_is_a_list"]


@pytest.mark.parametrize("case", CASES)
def test_bad_controller_file_names_file_and_field(tmp_path, case):
    doc, patterns = _case(case)
    p = _write(tmp_path, doc)
    with pytest.raises(InputError) as e:
        mu.load(p)
    assert e.value.exit_code == EXIT_BAD_INPUT
    assert len(e.value.problems) == len(patterns)  # every problem, once
    for pat in patterns:
        assert any(re.search(rf"k\.json: {pat}", str(pr))
                   for pr in e.value.problems), (pat, str(e.value))


def test_the_committed_file_loads():
    f = mu.load(mu.DEFAULT_FILE)
    n = _n()
    assert f.A.shape == (n, n) and f.B.shape == (n, 2) and f.C.shape == (1, n)
    assert f.D.shape == (1, 2)


def test_bad_controller_file_through_the_cli(tmp_path, capsys):
    """`analyze leg --controller FILE` loads with mu.load: exit 2, file and field on stderr,
    one JSON object on stdout."""
    doc, _ = _case("nan_in_A")
    p = _write(tmp_path, doc)
    code = main(["analyze", "leg", "--controller", str(p), "--json"])
    out, err = capsys.readouterr()
    assert code == EXIT_BAD_INPUT
    assert "k.json: controller.A: expected finite numbers" in err
    j = json.loads(out)
    assert j["outcome"] == "bad_input" and j["exit_code"] == 2


def test_a_controller_that_does_not_stabilise_the_leg_is_bad_input(tmp_path, capsys):
    """A well-formed file whose controller leaves the linearised leg unstable (here D = 0, a
    controller that commands nothing): exit 2 naming the file, before any step."""
    doc = _doc()
    doc["controller"]["D"] = [[0.0, 0.0]]
    doc["controller"]["C"] = [[0.0] * _n()]
    p = _write(tmp_path, doc)
    code = main(["run", "scenarios/leg_mu_settle.toml", "--set", f'controller.file="{p}"',
                 "--json", "--out", str(tmp_path / "r.mcap")])
    out, err = capsys.readouterr()
    assert code == EXIT_BAD_INPUT
    assert "k.json: controller: expected a controller that stabilises" in err
    assert json.loads(out)["outcome"] == "bad_input"


def test_bad_antiwindup_is_bad_input_naming_the_field(tmp_path, capsys):
    """controller.antiwindup outside ("none", "observer"): exit 2, the scenario and the field
    named, before any step."""
    code = main(["run", "scenarios/leg_mu_settle.toml", "--set", 'controller.antiwindup="kalman"',
                 "--json", "--out", str(tmp_path / "r.mcap")])
    out, err = capsys.readouterr()
    assert code == EXIT_BAD_INPUT
    assert "controller.antiwindup" in err and "'none' or 'observer'" in err
    assert json.loads(out)["outcome"] == "bad_input"


def test_antiwindup_observer_only_acts_when_saturated():
    """Unsaturated, "observer" and "none" are the same controller; saturated, only "observer"
    moves the state by L (u_sat − u)."""
    f = mu.load(mu.DEFAULT_FILE)
    a = mu.MuController("c", f, 1e-3, antiwindup="none")
    b = mu.MuController("c", f, 1e-3, antiwindup="observer")
    assert not a.L.any() and b.L.any()
    y = np.array([f.theta1o, f.theta2o]) + 1e-5
    for c in (a, b):
        c.start(0)
        c.step(0, 1_000_000, y)
    assert np.allclose(a._x, b._x)  # |u| ≪ 13.3 N·m: no correction
    big = np.array([f.theta1o, f.theta2o]) + np.radians([0.5, 0.0])  # ~57 N·m through D
    ta, tb = (float(c.step(1_000_000, 1_000_000, big)[0]) for c in (a, b))
    assert ta == tb == pytest.approx(13.3) or ta == tb == pytest.approx(-13.3)
    assert not np.allclose(a._x, b._x)
