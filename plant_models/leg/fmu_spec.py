"""The Leg FMU's interface: its one variable list, and the reference run (reference.csv).

Value references follow list order; build.py turns this list into modelDescription.xml and
model_vars.h. Parameter names, defaults, units and descriptions come from derive.py, so the
physics engineer's table is the only one.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from plant_models.leg import derive
from plant_models.modeldesc import ModelSpec, ReferenceCase, Var

HERE = Path(__file__).resolve().parent
STATES = ("theta1", "theta2", "omega1", "omega2")
INPUTS = ("tau_knee", "d1", "d2")

#: default initial posture: the upright equilibrium of the paper, theta1o = 90 deg
THETA1_EQ = math.pi / 2
THETA2_EQ, T_EQ = derive.equilibrium(THETA1_EQ)


NON_NEGATIVE = ("M1", "M2", "I1", "I2", "L1", "n", "Im")


def _variables() -> tuple[Var, ...]:
    inputs = (
        Var("tau_knee", "input", "N.m", "knee torque on link 2 (joint side of the transmission)", 0.0),
        Var("d1", "input", "N.m", "disturbance torque on link 1 about the pivot", 0.0),
        Var("d2", "input", "N.m", "disturbance torque on link 2 about the knee (reacts on link 1)", 0.0),
    )
    everything = STATES + INPUTS
    outputs = (
        Var("theta1", "output", "rad", "angle of link 1 from the horizontal, CCW positive",
            depends=("theta1",), init_depends=("theta1_0",)),
        Var("theta2", "output", "rad", "angle of link 2 relative to link 1, CCW positive",
            depends=("theta2",), init_depends=("theta2_0",)),
        Var("omega1", "output", "rad/s", "angular velocity of link 1",
            depends=("omega1",), init_depends=("omega1_0",)),
        Var("omega2", "output", "rad/s", "angular velocity of link 2 relative to link 1",
            depends=("omega2",), init_depends=("omega2_0",)),
        # a position: geometry and masses only, never velocities or torques
        Var("com_x", "output", "m", "horizontal position of the centre of mass from the pivot",
            depends=("theta1", "theta2"),
            init_depends=("theta1_0", "theta2_0", "L1", "Lc1x", "Lc1y", "Lc2", "M1", "M2")),
    )
    derivatives = (
        Var("der(theta1)", "local", "rad/s", "time derivative of theta1", derivative_of="theta1",
            depends=("omega1",), init_depends=("omega1_0",)),
        Var("der(theta2)", "local", "rad/s", "time derivative of theta2", derivative_of="theta2",
            depends=("omega2",), init_depends=("omega2_0",)),
        Var("der(omega1)", "local", "rad/s2", "time derivative of omega1", derivative_of="omega1",
            depends=everything),
        Var("der(omega2)", "local", "rad/s2", "time derivative of omega2", derivative_of="omega2",
            depends=everything),
    )
    # model.c refuses M1, M2, I1, I2, L1, n <= 0 and Im < 0 at initialisation; FMI has no
    # exclusive bound, so min = 0 lets the master refuse a negative value before the run
    physical = tuple(
        Var(k, "parameter", derive.PARAM_UNITS[k], derive.PARAM_DESCRIPTIONS[k], derive.PARAMS[k],
            min=0.0 if k in NON_NEGATIVE else None)
        for k in derive.PARAM_NAMES)
    initial = (
        Var("theta1_0", "parameter", "rad", "initial theta1 (default: upright, 90 deg)", THETA1_EQ),
        Var("theta2_0", "parameter", "rad", "initial theta2 (default: equilibrium for theta1_0 default)",
            THETA2_EQ),
        Var("omega1_0", "parameter", "rad/s", "initial omega1", 0.0),
        Var("omega2_0", "parameter", "rad/s", "initial omega2", 0.0),
        Var("internal_step", "parameter", "s",
            "longest RK4 sub-step inside one co-simulation step", 1e-4),
    )
    return inputs + outputs + derivatives + physical + initial


def solve_reference(case: ReferenceCase) -> np.ndarray:
    """Rows [t, theta1, theta2, omega1, omega2, com_x] from derive.numeric_rhs, inputs held.

    DOP853 at rtol = atol = 1e-12: its own error is orders below the 1e-6 rad the FMU is
    held to, so differences measure the FMU (RK4, 1e-4 s) and not the oracle.
    """
    sv = dict(case.start_values)
    params = {k: sv.pop(k) for k in list(sv) if k in derive.PARAM_NAMES}
    defaults = {v.name: v.start for v in LEG.variables if v.start is not None}
    x0 = [sv.get(f"{s}_0", defaults[f"{s}_0"]) for s in STATES]
    u = tuple(sv.get(k, defaults[k]) for k in INPUTS)
    f = derive.numeric_rhs(params or None)
    n = int(round(case.stop_time / case.interval))
    t_eval = np.arange(n + 1) * case.interval
    sol = solve_ivp(lambda t, x: f(t, x, u), (0.0, t_eval[-1]), x0, method="DOP853",
                    rtol=1e-12, atol=1e-12, t_eval=t_eval)
    if not sol.success:
        raise RuntimeError(f"reference solve failed: {sol.message}")
    com = [derive.com_x(x, params or None) for x in sol.y.T]
    return np.column_stack([sol.t, sol.y.T, com])


#: away from equilibrium, knee torque held at Teq: a 5 s swing through the nonlinearity
REFERENCE = ReferenceCase(
    start_values={"theta1_0": THETA1_EQ + 0.05, "theta2_0": THETA2_EQ - 0.1, "tau_knee": T_EQ},
    stop_time=5.0, interval=0.01, columns=STATES + ("com_x",), solve=solve_reference)

LEG = ModelSpec(
    name="Leg",
    description="Underactuated two-link leg on a pivot, knee motor through a transmission",
    folder=HERE,
    variables=_variables(),
    c_files=("model.c", "leg_generated.h"),
    generated=(("leg_generated.h", "derive.py", derive.write_c),),
    extra_inputs=(Path(__file__).resolve(),),
    reference=REFERENCE,
)
