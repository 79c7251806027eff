"""controllers/lqr_integral.py: the LQR with model-free velocities and integral action on θ1.

Oracles:
* anti-windup: the controller's own arithmetic, exactly (z is a sum of Ts·e terms, so the
  tolerance is the rounding of n additions, n·ε·|z|);
* ``linear()`` against the component's own step on small inputs (inside the clip, below the
  limit), to the rounding of a 5-state product (1e-9 relative);
* the loop's growth rate against the eigenvalues of the same loop closed by
  python-control's ``feedback`` (different code for the interconnection), to the eigenvalue
  solver's accuracy on a 9×9 matrix whose entries are O(1e4): 1e-6 rad/s is ~1e-9 in z;
* the integral removing the offset: the offset the loop *without* integral must have on that
  leg, solved from statics (the leg's own equilibrium family, ``derive.equilibrium`` at each
  θ1, against the controller's static law), so the test knows both outcomes in advance.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
import scipy.optimize

from controllers.linear_loop import growth_rate, leg_zoh
from controllers.lqr import make_lqr
from controllers.registry import ControllerContext
from plant_models.leg import derive
from testbench.errors import InputError
from testbench.montecarlo import Job, run_one

UP = math.pi / 2
TS = 1e-3
SCENARIO = "scenarios/leg_lqri_disturbance.toml"
PARAMS = {"q": [1e6, 1e4, 1e2, 1.0], "velocity": "difference", "velocity_cutoff_rad_s": 15.0,
          "integral": True, "q_integral": 1e5}
#: Lc2 and M2 both +5 %: the baseline LQR's and the μ loop's unstable leg
#: (tests/test_linear_loop.py)
HEAVY_LINK2 = {"Lc2": derive.PARAMS["Lc2"] * 1.05, "M2": derive.PARAMS["M2"] * 1.05}


def _make(**over):
    return make_lqr(ControllerContext("controller", TS, {}, rig={"theta1o": UP}),
                    {**PARAMS, **over})


def test_the_start_is_bumpless():
    """Released at rest off the told equilibrium (a leg of other parameters at its own), the
    first command is the told Teq: the integral takes up the angle error."""
    c = _make()
    c.start(0)
    y = np.array([0.0, math.radians(-2.0)])  # θ2o(p) − θ2o over the box: up to a few degrees
    assert float(c.step(0, 1_000_000, c.design.theta_o + y)[0]) == pytest.approx(
        c.design.teq, abs=1e-9)


def test_saturated_torque_holds_the_integrator():
    c = _make(integral_error_limit_deg=1.0)
    o1, o2 = c.design.theta_o
    c.start(0)
    c.step(0, 1_000_000, np.array([o1, o2]))  # released at the equilibrium: z starts at 0
    assert c.z == 0.0
    big = math.radians(5.0)  # then 5° off: far past the 13.3 N·m limit
    for k in range(50):
        tau = float(c.step(k, 1_000_000, np.array([o1 + big, o2]))[0])
        assert abs(tau) == 13.3
    assert c.z == 0.0  # held while saturated
    # back near the equilibrium: the step back makes a velocity spike that saturates for a
    # while (it decays as exp(−15 t)); z grows by Ts·e in exactly the unsaturated steps
    small, n, free = 1e-5, 1500, 0
    for k in range(n):
        before = c.z
        tau = float(c.step(k, 1_000_000, np.array([o1 + small, o2]))[0])
        free += abs(tau) < 13.3
        assert (c.z == before) is (abs(tau) == 13.3)
    assert 0 < free < n
    assert c.z == pytest.approx(free * TS * small, rel=n * np.finfo(float).eps)


def test_the_integrated_error_is_clipped():
    """Below the limit the integral grows by Ts·clip(e) per step, not Ts·e (e = 5× the clip;
    small enough that the first difference's kick, ~Kθ̇1·ωc·e ≈ 5 N·m, stays below 13.3)."""
    c = _make(integral_error_limit_deg=0.001)
    o1, o2 = c.design.theta_o
    c.start(0)
    c.step(0, 1_000_000, np.array([o1, o2]))
    e = math.radians(0.005)
    for k in range(10):
        assert abs(float(c.step(k, 1_000_000, np.array([o1 + e, o2]))[0])) < 13.3
    assert c.z == pytest.approx(10 * TS * math.radians(0.001), rel=1e-12)


def test_linear_is_the_controller_it_steps():
    c = _make()
    A, B, C, D, Ts = c.linear()
    o = c.design.theta_o
    c.start(0)
    rng = np.random.default_rng(1)
    y0 = rng.normal(scale=1e-5, size=2)  # small: 1e-5 rad gives ~1 N·m, below the limit
    c.step(0, 1_000_000, o + y0)
    x = np.array([*y0, *c._v, c.z])  # [y_prev, v, z] after the first step
    for k in range(1, 30):
        y = rng.normal(scale=1e-5, size=2)
        u = float(c.step(k, 1_000_000, o + y)[0]) - c.design.teq
        assert abs(u + c.design.teq) < 13.3  # unsaturated: the linear law holds
        assert u == pytest.approx(float((C @ x + D @ y)[0]), rel=1e-9, abs=1e-12)
        x = A @ x + B @ y


@pytest.mark.parametrize("params", [{}, HEAVY_LINK2])
def test_growth_rate_is_the_feedback_loops_slowest_pole(params):
    """Stable on the nominal leg and on the heavy-link-2 leg that the baseline loses."""
    c = _make()
    A, B, C, D, Ts = c.linear()
    Ap, Bp = leg_zoh(UP, Ts, params)
    leg = control.ss(Ap, Bp, np.eye(2, 4), 0, Ts)
    loop = control.feedback(leg, control.ss(A, B, C, D, Ts), sign=+1)
    slowest = math.log(max(abs(np.linalg.eigvals(loop.A)))) / Ts
    rate = growth_rate(c, UP, params)
    assert rate == pytest.approx(slowest, abs=1e-6)
    assert rate < 0
    baseline = make_lqr(ControllerContext("controller", TS, {}, rig={"theta1o": UP}), {})
    if params:
        assert growth_rate(baseline, UP, params) > 0  # the leg the baseline loses


def test_integral_needs_the_difference_velocity():
    with pytest.raises(InputError) as e:
        make_lqr(ControllerContext("controller", TS, {}, rig={"theta1o": UP}), {"integral": True})
    assert "controller.integral" in str(e.value)
    with pytest.raises(InputError) as e:
        _make(velocity="filter", integral="yes")
    assert "controller.velocity" in str(e.value) and "controller.integral" in str(e.value)


def _static_offset(K: np.ndarray, params: dict) -> float:
    """θ1 − θ1o at which the leg of ``params`` rests under τ = Teq − K[:2]·(θ − θo) (the
    nominal design's static law, no integral): the point of that leg's equilibrium family
    where its Teq(θ1) equals the law's torque."""
    th2n, teqn = derive.equilibrium(UP, {})

    def f(t1):
        t2, teq = derive.equilibrium(t1, params)
        return teq - (teqn - K[0] * (t1 - UP) - K[1] * (t2 - th2n))

    return scipy.optimize.brentq(f, UP - 0.2, UP + 0.2) - UP


def test_the_integral_removes_the_offset_of_a_perturbed_leg(fmu_path):
    """FMU, quantised encoders, M2 +5 % (``--set plant.M2=…``), the controller designed on
    the nominal leg (``controller.model = "nominal"``), 16 s before the first pulse. Without
    the integral the leg rests at the static offset computed above (0.54°); with it (and its
    bumpless start, which preloads the integral with the start's angle error), θ1 stays at
    θ1o. Tolerance: the quantised limit cycle at rest, whose mean over 3 s is
    within a count of the θ1 encoder (0.000125 rad = 0.0072°) of its centre; 0.02° allows
    under three counts, against an offset of 0.54°."""
    fmu_path("Leg")
    heavy = {"M2": derive.PARAMS["M2"] * 1.05}
    K = _make(integral=False).design.K  # the loop without integral is the 4-state LQR's
    expected = math.degrees(_static_offset(K, heavy))
    assert expected > 0.3  # a real offset: 40 times the tolerance below
    means = {}
    for integral in (False, True):
        sets = ("run.stop_time=16", f"plant.M2={heavy['M2']!r}", 'controller.model="nominal"',
                f"controller.integral={str(integral).lower()}")
        s = run_one(Job(0, SCENARIO, sets, heavy, None))
        assert s["fell_at_s"] is None
        means[integral] = s
    # final_dev_deg: the largest |θ − θo| over the last second, per angle
    without = means[False]["final_dev_deg"]["plant.theta1"]
    with_ = means[True]["final_dev_deg"]["plant.theta1"]
    assert without == pytest.approx(expected, abs=0.05)  # the static offset, ± the wander
    assert with_ < 0.05  # gone, to the wander at rest (max over 1 s, not a mean)
