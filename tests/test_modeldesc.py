"""The variable-list checks in plant_models/modeldesc.py: every problem reported at once."""

from pathlib import Path

import pytest

from plant_models.modeldesc import ModelSpec, Var, model_description_xml, vars_header


def spec(*variables: Var) -> ModelSpec:
    return ModelSpec(name="Bad", description="", folder=Path("."), variables=variables, c_files=())


def test_every_problem_is_listed_together():
    bad = spec(
        Var("x", "output", "rad", ""),
        Var("x", "input", "furlong", "", 0.0),
        Var("p", "parameter", "s", ""),  # no start
        Var("der(y)", "local", "rad/s", "", derivative_of="y"),
    )
    with pytest.raises(ValueError) as info:
        model_description_xml(bad, "{guid}", ())
    text = str(info.value)
    for fragment in ("duplicate names: ['x']", "unit 'furlong'", "p: start must be given",
                     "unknown variable 'y'", "internal_step"):
        assert fragment in text


def test_xml_and_header_agree_on_value_references():
    good = spec(
        Var("u", "input", "N.m", "torque", 0.0),
        Var("q", "output", "rad", "angle", depends=("q",)),
        Var("der(q)", "local", "rad/s", "rate", derivative_of="q", depends=("u",)),
        Var("internal_step", "parameter", "s", "sub-step", 1e-4),
    )
    xml = model_description_xml(good, "{g}", ("a.c",))
    header = vars_header(good, "{g}")
    for vr, name in enumerate(("u", "q", "der(q)", "internal_step")):
        assert f'name="{name}" valueReference="{vr}"' in xml
    for vr, c in enumerate(("u", "q", "der_q", "internal_step")):
        assert f"#define VR_{c} {vr} " in header
    assert '<Real unit="rad/s" derivative="2" />' in xml
    assert "#define N_STATES 1" in header
