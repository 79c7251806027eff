"""The leg's one linear model (plant_models/leg/linear.py) and its users.

Oracles: the generated Jacobians (``derive.linearize``, checked against sympy in
test_leg_derivation.py), python-control's ``c2d`` for the zero-order hold (an independent
implementation of the same exponential; both are exact, so they agree to rounding, 1e-12
relative on entries of order 1), and the rest structure A = [[0, I], [h⁻¹g, 0]] with h, g
taken from the model itself (rounding, 1e-9 relative).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant_models.leg import derive
from plant_models.leg.linear import C, LinearLeg, from_mechanics, linear_leg, physical

UP = math.pi / 2


def test_the_model_is_the_jacobian_at_the_equilibrium():
    params = {"M2": 8.58, "I1": 0.6}
    leg = linear_leg(UP, {**params, "theta1_0": 1.0, "internal_step": 1e-4})  # non-physical keys ignored
    th2o, teq = derive.equilibrium(UP, params)
    A, B, E = derive.linearize(UP, params)
    assert (leg.theta1o, leg.theta2o, leg.teq) == (UP, th2o, teq)
    np.testing.assert_array_equal(leg.A, A)
    np.testing.assert_array_equal(leg.B, B)
    np.testing.assert_array_equal(leg.E, E)
    np.testing.assert_array_equal(leg.C, np.eye(2, 4))
    assert physical({"M1": 18, "theta1_0": 1.0}) == {"M1": 18.0}


def test_zoh_agrees_with_python_control():
    control = pytest.importorskip("control")
    leg = linear_leg(math.radians(80), {"M1": 18.2})
    for Ts in (0.001, 0.01):
        d = control.c2d(control.ss(leg.A, np.hstack([leg.B, leg.E]), np.eye(4), 0), Ts)
        Ad, Bd = leg.zoh(Ts)
        _, Ed = leg.zoh_disturbance(Ts)
        np.testing.assert_allclose(Ad, d.A, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(np.hstack([Bd, Ed]), d.B, rtol=1e-12, atol=1e-14)


def test_rest_structure_from_h_and_g():
    leg = linear_leg(UP)
    hinv = leg.E[2:]  # E = [0; h⁻¹]
    h = np.linalg.inv(hinv)
    g = h @ leg.A[2:, :2]
    A, B, E = from_mechanics(h, g)
    np.testing.assert_allclose(A, leg.A, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(B, leg.B, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(E, leg.E, rtol=1e-9, atol=1e-12)
    # the knee torque enters as d2 does (derive.py: τ2 = T + d2)
    np.testing.assert_array_equal(leg.B[:, 0], leg.E[:, 1])


def test_the_users_share_it():
    from controllers import lqr, mu_plant
    from controllers.linear_loop import CP, leg_zoh
    from hil.leg_plant import physical as hil_physical
    from rigs.leg.analyze_limit import leg as limit_leg
    from rigs.leg.equilibrium import physical as rig_physical

    assert mu_plant.LegPlant is LinearLeg and isinstance(mu_plant.leg_plant(UP), LinearLeg)
    assert CP is C and lqr.C_MEAS is C
    assert hil_physical is physical and rig_physical is physical
    leg = linear_leg(UP, {"M2": 8.58})
    for a, b in zip(leg_zoh(UP, 0.001, {"M2": 8.58}), leg.zoh(0.001)):
        np.testing.assert_array_equal(a, b)
    d = lqr.design(UP, 0.001, lqr.LqrConfig(), {"M2": 8.58})
    np.testing.assert_array_equal(d.Ad, leg.zoh(0.001)[0])
    assert d.teq == leg.teq
    lim = limit_leg(UP, {"M2": 8.58})
    np.testing.assert_array_equal(lim.A, leg.A)
    assert lim.u_max == pytest.approx(13.3 - leg.teq, abs=1e-12)
