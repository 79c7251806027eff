"""System wiring: every problem in one InputError, the connection table, the bus layout.

Oracles: the wiring rules of DESIGN.md (every input driven exactly once, names exist, no dots
in component names) and the bus layout of testbench/system.py's docstring (outputs in
component order, then one slot per external input). All exact.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from testbench.component import FunctionComponent
from testbench.errors import EXIT_BAD_INPUT, InputError
from testbench.system import Connection, System


def comp(name, inputs=(), outputs=("y",)):
    return FunctionComponent(name, inputs, outputs, lambda t, u: np.zeros(len(outputs)))


def leg_like():
    """encoder -> controller -> plant, plant -> encoder, d1 external; plant.omega unused."""
    enc = comp("encoder", ["theta"], ["theta_m"])
    ctl = comp("controller", ["theta_m"], ["tau"])
    plant = comp("plant", ["tau", "d1"], ["theta", "omega"])
    return System([enc, ctl, plant],
                  ["plant.theta -> encoder.theta", "encoder.theta_m -> controller.theta_m",
                   "controller.tau -> plant.tau"],
                  externals=["plant.d1"], source="leg.toml")


def problems_of(**kw) -> list[str]:
    with pytest.raises(InputError) as info:
        System(source="sys.toml", **kw)
    return [str(p) for p in info.value.problems]


# ------------------------------------------------------------------ one problem at a time
@pytest.mark.parametrize("components, connections, externals, message", [
    pytest.param([comp("a", ["u"]), comp("b")], ["c.y -> a.u"], [],
                 "sys.toml: connections[0].source: expected a component in ['a', 'b'], got 'c'",
                 id="unknown-component"),
    pytest.param([comp("a", ["u"]), comp("b")], ["b.z -> a.u"], [],
                 "sys.toml: connections[0].source: expected an output of b in ['y'], got 'z'",
                 id="unknown-output"),
    pytest.param([comp("a", ["u"]), comp("b")], ["b.y -> a.v"], ["a.u"],
                 "sys.toml: connections[0].target: expected an input of a in ['u'], got 'v'",
                 id="unknown-input"),
    pytest.param([comp("a", ["u"]), comp("b"), comp("c")], ["b.y -> a.u", "c.y -> a.u"], [],
                 "sys.toml: a.u: expected exactly one driver, got b.y and c.y",
                 id="driven-twice"),
    pytest.param([comp("a", ["u"]), comp("b")], ["b.y -> a.u"], ["a.u"],
                 "sys.toml: a.u: expected exactly one driver, got b.y and <scenario>",
                 id="driven-by-connection-and-scenario"),
    pytest.param([comp("a", ["u", "v"]), comp("b")], ["b.y -> a.u"], [],
                 "sys.toml: a.v: expected an input driven by a connection or the scenario, "
                 "got nothing", id="undriven"),
    pytest.param([comp("a.x", []), comp("b")], [], [],
                 "sys.toml: components[0].name: expected a non-empty name without dots, "
                 "got 'a.x'", id="dotted-name"),
    pytest.param([comp("", [])], [], [],
                 "sys.toml: components[0].name: expected a non-empty name without dots, got ''",
                 id="empty-name"),
    pytest.param([comp("a", []), comp("a", [])], [], [],
                 "sys.toml: components[1].name: expected a unique component name, "
                 "got 'a' twice", id="duplicate-component"),
    pytest.param([comp("a", ["u", "u"]), comp("b")], ["b.y -> a.u"], [],
                 "sys.toml: a.inputs: expected unique signal names, got u",
                 id="duplicate-input"),
    pytest.param([comp("a", ["u"], ["y"]), comp("b", ["v"], ["z"])],
                 ["a.y -> b.v", "b.z -> a.u", "a.y -> b.z"], [],
                 "sys.toml: connections[2].target: expected an input of b in ['v'], got 'z'",
                 id="output-as-target"),
    pytest.param([comp("a", ["u"])], ["y -> a.u"], [],
                 "sys.toml: connections[0].source: expected 'component.signal', got 'y'",
                 id="no-dot"),
    pytest.param([comp("a", ["u"])], [], ["a.w"],
                 "sys.toml: externals[0]: expected an input of a in ['u'], got 'w'",
                 id="unknown-external"),
])
def test_each_wiring_problem(components, connections, externals, message):
    with pytest.raises(InputError, match=re.escape(message)) as info:
        System(components, connections, externals, source="sys.toml")
    assert message in [str(p) for p in info.value.problems]
    assert info.value.exit_code == EXIT_BAD_INPUT
    assert isinstance(info.value, ValueError)  # InputError refines ValueError (STYLE.md)


def test_every_problem_is_reported_at_once():
    found = problems_of(
        components=[comp("a.b", []), comp("c", ["u", "v", "w"], ["y"]), comp("c", [], ["z"]),
                    comp("d", ["p"], ["q"])],
        connections=["nope.y -> c.u", "c.nosig -> d.p", "c.y -> c.v", "d.q -> c.v",
                     "c.y -> d.q"],
        externals=["c.v"])
    assert found == [
        "sys.toml: components[0].name: expected a non-empty name without dots, got 'a.b'",
        "sys.toml: components[2].name: expected a unique component name, got 'c' twice",
        "sys.toml: connections[0].source: expected a component in ['a.b', 'c', 'd'], "
        "got 'nope'",
        "sys.toml: connections[1].source: expected an output of c in ['y'], got 'nosig'",
        "sys.toml: connections[4].target: expected an input of d in ['p'], got 'q'",
        "sys.toml: c.u: expected an input driven by a connection or the scenario, got nothing",
        "sys.toml: c.v: expected exactly one driver, got c.y and d.q and <scenario>",
        "sys.toml: c.w: expected an input driven by a connection or the scenario, got nothing",
        "sys.toml: d.p: expected an input driven by a connection or the scenario, got nothing",
    ]


def test_duplicate_component_does_not_hide_the_first():
    # the second "a" has no inputs; connections to the first "a" must still resolve
    found = problems_of(components=[comp("a", ["u"]), comp("a", []), comp("b")],
                        connections=["b.y -> a.u"])
    assert found == ["sys.toml: components[1].name: expected a unique component name, "
                     "got 'a' twice"]


def test_duplicate_input_reported_once():
    found = problems_of(components=[comp("a", ["u", "u"])])
    assert found == ["sys.toml: a.inputs: expected unique signal names, got u",
                     "sys.toml: a.u: expected an input driven by a connection or the scenario, "
                     "got nothing"]


def test_connection_parse():
    assert Connection.parse(" a.x  ->b.y ") == Connection("a.x", "b.y")
    with pytest.raises(ValueError, match=r"expected 'a.x -> b.y', got 'a.x b.y'"):
        Connection.parse("a.x b.y")


# ------------------------------------------------------------------ a good system
def test_connection_table():
    s = leg_like()
    lines = s.connection_table().splitlines()
    assert re.fullmatch(r"input +<-  driven by", lines[0])
    assert set(lines[1]) == {"-"}
    rows = [tuple(part.strip() for part in line.split("<-")) for line in lines[2:-1]]
    assert rows == [("encoder.theta", "plant.theta"),
                    ("controller.theta_m", "encoder.theta_m"),
                    ("plant.tau", "controller.tau"),
                    ("plant.d1", "scenario (external)")]
    assert lines[-1] == "unused outputs: plant.omega"
    # the arrows line up: one column width for every row
    assert len({line.index("<-") for line in lines if "<-" in line}) == 1


def test_bus_layout_and_index_arrays():
    s = leg_like()
    assert s.signal_names == ("encoder.theta_m", "controller.tau", "plant.theta",
                              "plant.omega", "plant.d1")
    assert s.size == 5 and s.new_bus().shape == (5,) and not s.new_bus().any()
    assert s.slot == {n: i for i, n in enumerate(s.signal_names)}
    expect_out = {"encoder": [0], "controller": [1], "plant": [2, 3]}
    expect_in = {"encoder": [2], "controller": [0], "plant": [1, 4]}
    for name in ("encoder", "controller", "plant"):
        assert s.out_idx[name].dtype == np.intp and s.in_idx[name].dtype == np.intp
        assert s.out_idx[name].tolist() == expect_out[name]
        assert s.in_idx[name].tolist() == expect_in[name]
    assert s.external_idx.tolist() == [4]
    assert s.unused_outputs == ("plant.omega",)
    assert s.component("plant").name == "plant"


def test_gather_scatter_through_the_index_arrays():
    s = leg_like()
    bus = s.new_bus()
    bus[s.out_idx["plant"]] = [1.5, -2.0]
    bus[s.external_idx] = [0.25]
    bus[s.out_idx["controller"]] = [7.0]
    assert bus[s.in_idx["encoder"]].tolist() == [1.5]
    assert bus[s.in_idx["plant"]].tolist() == [7.0, 0.25]


def test_no_unused_outputs_no_line():
    a = comp("a", ["u"], ["y"])
    b = comp("b", ["v"], ["z"])
    s = System([a, b], ["a.y -> b.v", "b.z -> a.u"])
    assert s.unused_outputs == ()
    assert "unused" not in s.connection_table()


def test_component_without_inputs_or_outputs():
    s = System([comp("clock", [], []), comp("src", [], ["y"])])
    assert s.in_idx["clock"].tolist() == [] and s.out_idx["clock"].tolist() == []
    assert s.unused_outputs == ("src.y",)
    assert s.connection_table().splitlines()[-1] == "unused outputs: src.y"


# ------------------------------------------------------------------ hardening (issue 18)
class NoStep:
    name, inputs, outputs = "nostep", (), ("y",)

    def start(self, t0_ns):
        return np.zeros(1)


@pytest.mark.parametrize("thing, got", [
    (42, "42 (no method start, step, safe_stop, close; no valid name, inputs, outputs)"),
    (None, "None (no method start, step, safe_stop, close; no valid name, inputs, outputs)"),
    (NoStep(), "a NoStep (no method step, safe_stop, close)"),
])
def test_something_that_is_not_a_component_is_bad_input(thing, got):
    # it used to be an AttributeError inside the wiring check (exit 1)
    assert problems_of(components=[comp("a"), thing]) == [
        "sys.toml: components[1]: expected a Component (testbench/component.py): a str "
        f"`name`, tuples of str `inputs` and `outputs`, methods start, step, safe_stop, close, "
        f"got {got}"]
