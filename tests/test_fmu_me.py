"""Model exchange inside FmuComponent: state events, time events, event iteration.

Oracles:
- BouncingBall (h0 = 1 m, g = 9.81 m/s², e = 0.7, from its model description) in free
  flight is a parabola, which RK4 integrates exactly, so its bounce times are analytic:
  t1 = sqrt(2 h0 / g), t_{k+1} = t_k + 2 e^k g t1 / g. The integrator locates each crossing
  to event_tol = 1e-12 s and the errors add over the bounces: we assert 1e-9 s (the issue's
  bound) on every bounce before the ball comes to rest.
- fmpy's own model-exchange run (CVode, rtol 1e-8): its bounce times differ from ours by
  its own error, which we bound by |fmpy(rtol 1e-6) - fmpy(rtol 1e-8)| (plus 1e-9 s).
- BouncingBall's co-simulation form integrates with forward Euler at its
  fixedInternalStepSize d = 1e-3 s and sees the floor only at its step ends: its first
  bounce lags by up to d/2 (Euler) + d (detection) + one 1e-3 s sample; the impact speed's
  Euler error then compounds through the restitution, so bounce k is held to k²·2e-3 s.
- Stair: its counter steps at time events t = 1, 2, … s (its model description's
  documentation; reference CSV in extra/); each must be handled at that time exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy import simulate_fmu

from testbench.fmu import FmuComponent

from fmu_refs import ref_fmu, run_system

H0, G, E = 1.0, 9.81, 0.7


def analytic_bounces(n: int) -> np.ndarray:
    t1 = math.sqrt(2 * H0 / G)
    ts = [t1]
    for k in range(1, n):
        ts.append(ts[-1] + 2 * E ** k * G * t1 / G)
    return np.array(ts)


def me_bounces(path, dt_ns: int = 10_000_000, stop_s: float = 3.0, **kw) -> np.ndarray:
    fmu = FmuComponent("ball", path, interface="me", **kw)
    res = run_system([fmu], [], dt_ns, round(stop_s * 1e9 / dt_ns))
    assert res.outcome == "passed", res.fault
    return np.array([t for t, kind in fmu.events if kind == "state"])


def fmpy_bounces(path, rtol: float) -> np.ndarray:
    r = simulate_fmu(str(path), stop_time=3.0, step_size=0.01, fmi_type="ModelExchange",
                     relative_tolerance=rtol)
    t = r["time"]
    return t[1:][np.diff(t) == 0]  # fmpy records an event as two rows at one time


@pytest.mark.parametrize("version", [2, 3])
def test_bouncing_ball_bounces_at_the_analytic_times(version: int) -> None:
    path = ref_fmu(version, "BouncingBall")
    ours = me_bounces(path)
    exact = analytic_bounces(len(ours))
    # the ball rests once a bounce leaves it slower than v_min = 0.1 m/s: e^k g t1 < 0.1
    assert len(ours) >= 10
    assert np.max(np.abs(ours - exact)) < 1e-9, ours - exact
    # a sub-step shorter than the communication step changes nothing for a parabola
    fine = me_bounces(path, max_step=1e-3)
    assert np.max(np.abs(fine[:len(ours)] - exact[:len(fine)])) < 1e-9


@pytest.mark.parametrize("version", [2, 3])
def test_bouncing_ball_me_matches_fmpy_me(version: int) -> None:
    path = ref_fmu(version, "BouncingBall")
    ours = me_bounces(path)
    ref, rough = fmpy_bounces(path, 1e-8), fmpy_bounces(path, 1e-6)
    n = min(len(ours), len(ref), len(rough))
    assert n >= 8
    bound = np.abs(rough[:n] - ref[:n]) + 1e-9
    assert np.all(np.abs(ours[:n] - ref[:n]) <= bound), (ours[:n] - ref[:n], bound)


@pytest.mark.parametrize("version", [2, 3])
def test_bouncing_ball_me_matches_its_co_simulation_form(version: int) -> None:
    path = ref_fmu(version, "BouncingBall")
    ours = me_bounces(path)
    cs = FmuComponent("ball", path, interface="cs")
    res = run_system([cs], [], 1_000_000, 3000)
    v, t = res.recorder["ball.v"], res.recorder.t
    up = t[1:][(v[1:] > 0) & (v[:-1] <= 0)]  # first sample after each bounce
    n = min(6, len(up))
    assert n == 6
    k = np.arange(1, n + 1)
    assert np.all(np.abs(up[:n] - ours[:n]) <= k ** 2 * 2e-3), up[:n] - ours[:n]


@pytest.mark.parametrize("version", [2, 3])
def test_stair_time_events_are_handled_at_their_times(version: int) -> None:
    path = ref_fmu(version, "Stair")
    fmu = FmuComponent("stair", path, interface="me")
    res = run_system([fmu], [], 300_000_000, 40)  # 0.3 s: no event falls on a step end
    assert res.outcome == "passed", res.fault
    times = [t for t, kind in fmu.events if kind == "time"]
    assert times == pytest.approx([1.0 * k for k in range(1, len(times) + 1)], abs=1e-12)
    assert len(times) >= 8
    counter, t = res.recorder["stair.counter"], res.recorder.t
    # between events the counter is the number of whole seconds passed (+1 from its start
    # value); it stops at 10 when the FMU ends the simulation (terminateSimulation at t = 9)
    expected = np.minimum(np.floor(t + 1e-12) + 1, 10)
    np.testing.assert_array_equal(counter, expected)
    assert ("terminate" in [k for _, k in fmu.events])


def test_leg_as_model_exchange_equals_its_co_simulation(fmu_path) -> None:
    """Our Leg.fmu's co-simulation step is RK4 at internal_step = 1e-4 s (plant_models/fmi);
    as model exchange at max_step = 1e-4 s the same method runs outside the FMU, so the two
    agree to rounding (1e-12 rad after 2 s from theta2 = 0.3 rad, falling)."""
    path = fmu_path("Leg")
    outs = ("theta1", "theta2", "omega1", "omega2")
    ext = ["plant.tau_knee", "plant.d1", "plant.d2"]
    n = 2000
    table = np.zeros((n, 3))
    table[:, 0] = 0.5  # a constant knee torque, held by both
    runs = []
    for kw in ({}, {"interface": "me", "max_step": 1e-4}):
        plant = FmuComponent("plant", path, {"theta2_0": 0.3}, outputs=outs, **kw)
        res = run_system([plant], [], 1_000_000, n, ext, table)
        assert res.outcome == "passed", res.fault
        runs.append(np.column_stack([res.recorder[f"plant.{o}"] for o in outs]))
    cs, me = runs
    assert np.max(np.abs(cs[-1] - cs[0])) > 0.1  # it moved
    assert np.max(np.abs(cs - me)) < 1e-12
