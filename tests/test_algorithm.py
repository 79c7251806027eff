"""The master algorithm: Gauss-Seidel vs Jacobi, integer time, rate dividers.

Oracles: the semantics stated in testbench/algorithm.py's docstring (GS: a component sees
what its predecessors wrote in the same step; Jacobi: the bus as it was at the start of the
step; step k covers [k*dt_ns, (k+1)*dt_ns); a divider-m component steps when k % m == 0 over
m*dt_ns and holds its outputs). Every comparison is exact (integers, or small whole floats).
"""

from __future__ import annotations

import numpy as np
import pytest

from testbench.algorithm import Algorithm
from testbench.component import Component, FunctionComponent
from testbench.errors import ComponentError
from testbench.system import System

DT_NS = 1_000_000


class Probe:
    """A mock component that records every call; ``fn(t_ns, dt_ns, u) -> y``."""

    def __init__(self, name, inputs, outputs, fn=None, y0=None):
        self.name = name
        self.inputs = tuple(inputs)
        self.outputs = tuple(outputs)
        self._fn = fn or (lambda t, dt, u: np.zeros(len(self.outputs)))
        self._y0 = np.zeros(len(self.outputs)) if y0 is None else np.asarray(y0, float)
        self.calls: list[tuple[int, int, list[float]]] = []
        self.started_at: int | None = None

    def start(self, t0_ns):
        self.started_at = t0_ns
        return self._y0.copy()

    def step(self, t_ns, dt_ns, u):
        self.calls.append((t_ns, dt_ns, u.tolist()))
        return np.asarray(self._fn(t_ns, dt_ns, u), float)

    def safe_stop(self):
        pass

    def close(self):
        pass


def counter(name="p"):
    """Outputs how many times it has stepped: 0 at t0, k+1 after step k."""
    n = [0]

    def fn(t, dt, u):
        n[0] += 1
        return [float(n[0])]

    return Probe(name, [], ["y"], fn)


def run_steps(alg: Algorithm, n: int) -> np.ndarray:
    bus = alg.system.new_bus()
    alg.start(bus, 0)
    for k in range(n):
        alg.step(k, bus)
    return bus


def test_probe_is_a_component():
    assert isinstance(Probe("x", [], []), Component)
    assert isinstance(FunctionComponent("x", [], [], lambda t, u: []), Component)


# ------------------------------------------------------------------ GS vs Jacobi
@pytest.mark.parametrize("kind, order, expect", [
    # producer first in GS: the consumer sees the producer's output of the same step (k+1)
    ("gauss-seidel", ("p", "c"), lambda k: k + 1),
    # consumer first in GS: it sees what the producer wrote in the previous step (k)
    ("gauss-seidel", ("c", "p"), lambda k: k),
    # Jacobi: the bus at the start of the step, whatever the order (k)
    ("jacobi", ("p", "c"), lambda k: k),
    ("jacobi", ("c", "p"), lambda k: k),
])
def test_what_the_consumer_sees(kind, order, expect):
    p, c = counter("p"), Probe("c", ["u"], ["z"])
    comps = {"p": p, "c": c}
    system = System([comps[n] for n in order], ["p.y -> c.u"])
    bus = run_steps(Algorithm(system, DT_NS, kind), 20)
    assert [u[0] for _, _, u in c.calls] == [float(expect(k)) for k in range(20)]
    assert bus[system.slot["p.y"]] == 20.0


def test_jacobi_feedback_loop_sees_only_the_snapshot():
    # a <-> b, each outputs its input + 1. Jacobi: both read the start-of-step bus, so after
    # k steps both hold k. Gauss-Seidel (a first): b sees a's new value, a sees b's old one.
    def plus_one(t, dt, u):
        return u + 1.0

    def system():
        a = Probe("a", ["u"], ["y"], plus_one)
        b = Probe("b", ["u"], ["y"], plus_one)
        return System([a, b], ["b.y -> a.u", "a.y -> b.u"]), a, b

    s, a, b = system()
    bus = run_steps(Algorithm(s, DT_NS, "jacobi"), 5)
    assert bus.tolist() == [5.0, 5.0]
    assert [u for _, _, u in a.calls] == [[float(k)] for k in range(5)]
    assert [u for _, _, u in b.calls] == [[float(k)] for k in range(5)]

    s, a, b = system()
    bus = run_steps(Algorithm(s, DT_NS, "gauss-seidel"), 5)
    # a: 0 -> 1 (b=0) ; b: a=1 -> 2 ; a: b=2 -> 3 ; b: 4 ; ... after 5 steps a=9, b=10
    assert bus.tolist() == [9.0, 10.0]
    assert [u[0] for _, _, u in b.calls] == [1.0, 3.0, 5.0, 7.0, 9.0]


def test_component_gets_a_copy_of_its_inputs_and_may_reuse_its_output():
    out = np.zeros(1)

    def reuse(t, dt, u):  # returns the same array every call, like FmuComponent
        out[0] = u[0] + 1
        u[0] = -99.0  # scribbling on its input must not touch the bus
        return out

    p = Probe("p", ["u"], ["y"], reuse)
    c = Probe("c", ["u"], ["z"])
    s = System([p, c], ["p.y -> c.u", "c.z -> p.u"])
    bus = run_steps(Algorithm(s, DT_NS), 3)
    assert bus[s.slot["p.y"]] == 1.0  # c.z stays 0, so p.y = 0 + 1 every step
    assert [u for _, _, u in c.calls] == [[1.0], [1.0], [1.0]]


# ------------------------------------------------------------------ integer time
def test_integer_time_has_no_drift_over_1e5_steps():
    dt_ns = 100_000  # 0.1 ms: 1e-4 s is not exact in binary, k * 1e-4 drifts if accumulated
    n = 100_000
    seen_t: list[int] = []
    seen_dt: list[int] = []
    seen_s: list[float] = []

    class Clocked(Probe):
        def step(self, t_ns, dt, u):
            seen_t.append(t_ns)
            seen_dt.append(dt)
            return self._y0

    f = FunctionComponent("f", [], ["y"], lambda t, u: (seen_s.append(t), [0.0])[1])
    s = System([Clocked("c", [], ["y"]), f])
    alg = Algorithm(s, dt_ns)
    run_steps(alg, n)
    assert all(type(t) is int for t in seen_t) and all(type(d) is int for d in seen_dt)
    assert seen_t == list(range(0, n * dt_ns, dt_ns))  # t_ns = k * dt_ns, exactly
    assert set(seen_dt) == {dt_ns}
    assert seen_t[-1] == 9_999_900_000
    # floats only at the component boundary, computed from the exact integer each step
    assert seen_s == [k * dt_ns * 1e-9 for k in range(n)]
    assert seen_s[-1] == pytest.approx(9.9999, rel=0, abs=1e-15)
    # the oracle bites: summing dt in floating point would have drifted by now
    acc = 0.0
    for _ in range(n - 1):
        acc += dt_ns * 1e-9
    assert acc != seen_s[-1] and abs(acc - 9.9999) > 1e-12


def test_start_time_is_passed_as_integer():
    p = Probe("p", [], ["y"])
    alg = Algorithm(System([p]), DT_NS)
    alg.start(alg.system.new_bus(), 0)
    assert p.started_at == 0 and type(p.started_at) is int


@pytest.mark.parametrize("dt", [0, -1])
def test_step_must_be_positive(dt):
    with pytest.raises(ValueError, match="dt_ns must be a positive integer"):
        Algorithm(System([Probe("p", [], [])]), dt)


# ------------------------------------------------------------------ rate dividers
@pytest.mark.parametrize("kind", ["gauss-seidel", "jacobi"])
def test_divider_10_steps_every_10th_step_with_10_dt_and_holds(kind):
    ctl = counter("ctl")  # a 100 Hz controller over a 1 kHz plant
    plant = Probe("plant", ["u"], ["x"])
    s = System([ctl, plant], ["ctl.y -> plant.u"])
    alg = Algorithm(s, DT_NS, kind, dividers={"ctl": 10})
    run_steps(alg, 35)
    assert [(t, dt) for t, dt, _ in ctl.calls] == [(k * DT_NS, 10 * DT_NS)
                                                   for k in (0, 10, 20, 30)]
    assert [(t, dt) for t, dt, _ in plant.calls] == [(k * DT_NS, DT_NS) for k in range(35)]
    seen = [u[0] for _, _, u in plant.calls]
    if kind == "gauss-seidel":  # the controller's output of step 10m is seen from step 10m on
        assert seen == [float(k // 10 + 1) for k in range(35)]
    else:  # Jacobi: one step later, then held
        assert seen == [0.0] + [float((k - 1) // 10 + 1) for k in range(1, 35)]


def test_divider_on_the_consumer_samples_held_input():
    src = counter("src")
    slow = Probe("slow", ["u"], ["z"])
    s = System([src, slow], ["src.y -> slow.u"])
    run_steps(Algorithm(s, DT_NS, dividers={"slow": 4}), 12)
    assert [(t, dt, u) for t, dt, u in slow.calls] == [
        (0, 4 * DT_NS, [1.0]), (4 * DT_NS, 4 * DT_NS, [5.0]), (8 * DT_NS, 4 * DT_NS, [9.0])]


# ------------------------------------------------------------------ faults
def test_start_returning_wrong_length_is_a_fault_of_that_component():
    bad = Probe("bad", [], ["a", "b"], y0=[1.0])
    alg = Algorithm(System([Probe("ok", [], ["y"]), bad]), DT_NS)
    with pytest.raises(ComponentError, match=r"^bad: start returned 1 values for 2 outputs$"):
        alg.start(alg.system.new_bus(), 0)


def test_wrap_names_the_component_being_called():
    def boom(t, dt, u):
        raise ZeroDivisionError("nope")

    s = System([Probe("a", [], ["y"]), Probe("b", [], ["y"], boom)])
    alg = Algorithm(s, DT_NS)
    bus = s.new_bus()
    alg.start(bus, 0)
    with pytest.raises(ZeroDivisionError) as info:
        alg.step(0, bus)
    err = alg.wrap(info.value)
    assert isinstance(err, ComponentError)
    assert err.component == "b" and str(err) == "b: ZeroDivisionError: nope"
    already = ComponentError("x", "already typed")
    assert alg.wrap(already) is already
