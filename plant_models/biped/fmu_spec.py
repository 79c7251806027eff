"""The Biped FMU's interface: its one variable list, and the reference run (reference.csv).

Value references follow list order (modeldesc.py). Parameter names, defaults, units and
descriptions come from derive.py. The default initial state is Δ(σ(1.6 rad/s)), the state
just after an impact on the paper's limit cycle neighbourhood (θ1d = π/8, θ3d = π/6).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from plant_models.biped import derive
from plant_models.modeldesc import ModelSpec, ReferenceCase, Var

HERE = Path(__file__).resolve().parent
STATES = ("theta1", "theta2", "theta3", "omega1", "omega2", "omega3")
INPUTS = ("u1", "u2")
IMPACT_OUTPUTS = ("impacts", "t_impact", "omega1_minus", "force_ratio", "swing_foot_vz")
THETA1D = math.pi / 8
X0 = derive.impact(derive.sigma(1.6, THETA1D, math.pi / 6))["x_plus"]

_STATE_DOC = {
    "theta1": ("rad", "stance leg angle, clockwise from the vertical"),
    "theta2": ("rad", "swing leg angle, clockwise from the vertical"),
    "theta3": ("rad", "torso angle, clockwise from the vertical"),
    "omega1": ("rad/s", "stance leg angular velocity"),
    "omega2": ("rad/s", "swing leg angular velocity"),
    "omega3": ("rad/s", "torso angular velocity"),
}


def _variables() -> tuple[Var, ...]:
    inputs = (
        Var("u1", "input", "N.m", "torque between torso and stance leg (on the leg: -u1)", 0.0),
        Var("u2", "input", "N.m", "torque between torso and swing leg (on the leg: -u2)", 0.0),
    )
    outputs = tuple(Var(s, "output", *_STATE_DOC[s], depends=(s,), init_depends=(f"{s}_0",))
                    for s in STATES)
    # impact records change only at impacts: they depend on the states (and past), so "all"
    outputs += (
        Var("impacts", "output", "1", "number of impacts so far (legs swapped each time)"),
        Var("t_impact", "output", "s", "time of the last impact (0 before the first)"),
        Var("omega1_minus", "output", "rad/s", "stance leg velocity just before the last impact"),
        Var("force_ratio", "output", "1", "|F_T/F_N| of the impulsive ground force at the last impact"),
        Var("swing_foot_vz", "output", "m/s",
            "vertical velocity of the new swing foot just after the last impact (> 0: lifts off)"),
    )
    derivatives = tuple(
        Var(f"der({s})", "local", "rad/s" if s.startswith("theta") else "rad/s2",
            f"time derivative of {s}", derivative_of=s,
            depends=((f"omega{s[-1]}",) if s.startswith("theta") else STATES + INPUTS),
            init_depends=((f"omega{s[-1]}_0",) if s.startswith("theta") else None))
        for s in STATES)
    physical = tuple(
        Var(k, "parameter", derive.PARAM_UNITS[k], derive.PARAM_DESCRIPTIONS[k], derive.PARAMS[k])
        for k in derive.PARAM_NAMES)
    other = (
        Var("theta1d", "parameter", "rad", "stance angle at which the swing leg hits the ground",
            THETA1D),
        *(Var(f"{s}_0", "parameter", _STATE_DOC[s][0], f"initial {s} (default: Δ(σ(1.6 rad/s)))",
              float(X0[i])) for i, s in enumerate(STATES)),
        Var("internal_step", "parameter", "s", "longest RK4 sub-step inside one co-simulation step",
            1e-4),
    )
    return inputs + outputs + derivatives + physical + other


def simulate_oracle(x0, u, stop_time: float, t_eval, params: dict | None = None,
                    theta1d: float = THETA1D):
    """DOP853 (rtol = atol = 1e-12) with terminal events at θ1 = θ1d, impact map, restart.

    Returns (rows [t, *STATES, *IMPACT_OUTPUTS] at t_eval, list of impact dicts).
    """
    def guard(t, x):
        return x[0] - theta1d
    guard.terminal, guard.direction = True, 1

    t0, x = 0.0, np.asarray(x0, float)
    rec = {"impacts": 0.0, "t_impact": 0.0, "omega1_minus": 0.0, "force_ratio": 0.0,
           "swing_foot_vz": 0.0}
    rows, impacts = [], []
    while True:
        sol = solve_ivp(lambda t, y: derive.rhs(y, u, params), (t0, stop_time), x,
                        method="DOP853", rtol=1e-12, atol=1e-12, events=guard, dense_output=True)
        if not sol.success:
            raise RuntimeError(f"reference solve failed: {sol.message}")
        t1 = sol.t_events[0][0] if sol.status == 1 else stop_time
        for t in t_eval:
            if t0 <= t < t1 or (sol.status == 0 and t == stop_time):
                rows.append([t, *sol.sol(t), *rec.values()])
        if sol.status != 1:
            break
        xm = sol.y_events[0][0]
        imp = derive.impact(xm, params)
        rec = {"impacts": rec["impacts"] + 1, "t_impact": t1, "omega1_minus": xm[3],
               "force_ratio": abs(imp["F"][0] / imp["F"][1]), "swing_foot_vz": imp["foot_v"][1]}
        impacts.append({"t": t1, "x_minus": xm, **imp})
        t0, x = t1, imp["x_plus"]
    return np.array(rows), impacts


def solve_reference(case: ReferenceCase) -> np.ndarray:
    sv = dict(case.start_values)
    n = int(round(case.stop_time / case.interval))
    t_eval = np.arange(n + 1) * case.interval
    rows, _ = simulate_oracle(X0, (sv["u1"], sv["u2"]), t_eval[-1], t_eval)
    return rows


#: from Δ(σ(1.6)), torques held at u1 = −40, u2 = 0 N·m: two impacts (0.890 s and 0.999 s)
REFERENCE = ReferenceCase(start_values={"u1": -40.0, "u2": 0.0}, stop_time=1.2, interval=0.005,
                          columns=STATES + IMPACT_OUTPUTS, solve=solve_reference)

BIPED = ModelSpec(
    name="Biped",
    description="Five-DOF planar biped with torso (Grizzle, Abba, Plestan 1999), rigid impacts",
    folder=HERE,
    variables=_variables(),
    c_files=("model.c", "biped_generated.h"),
    generated=(("biped_generated.h", "derive.py", derive.write_all),),
    extra_inputs=(Path(__file__).resolve(),),
    n_event_indicators=1,
    has_cs_step=True,
    has_event_update=True,
    default_experiment=(0.0, 1.0, 1e-3),
    reference=REFERENCE,
)
