"""Bounds on the leg scenario's start state and disturbance sizes, checked when it loads.

    from rigs.leg.bounds import check_leg
    check_leg(checker, plant_params, initial, disturbances, stop_time)   # problems -> checker

A value beyond them is no experiment the plant FMU can carry out (its state turns non-finite
at run time, a component fault), so it is bad input, exit 2, naming the field and the bound:

* **Rates** (``initial.omega1``/``omega2``, ``[plant] omega1_0``/``omega2_0``): at most
  ``RAD_PER_SUBSTEP`` radian per RK4 sub-step of the FMU, |ω| <= 1 / internal_step
  (1e4 rad/s at the Leg FMU's 1e-4 s). Classic RK4 is unstable on a rotation once
  |ω| h > 2.83 (its stability boundary on the imaginary axis, 2√2), and the leg's Coriolis
  terms make its own rates such a rotation; one radian keeps a margin of 2.8.
* **Absolute start angles** (``[plant] theta1_0``/``theta2_0``): within ±π rad, half a turn
  either way, as ``initial.theta*_deg`` are within ±180° (beyond, the same pose).
* **Disturbance torques** (``amplitude``, a noise's ``std``): the angular impulse
  |amplitude| × T must not take the leg, from rest, past that rate bound:
  |amplitude| <= λmin(H) · ω_max / T, where λmin(H) is the smallest eigenvalue of the leg's
  mass matrix over every knee angle (the least inertia any torque on d1, d2 meets:
  |θ̈| <= |τ| / λmin(H)), and T the time the torque acts one way: a pulse's or ramp's
  duration, a sine's half period (or its duration, if shorter), otherwise from its start to
  run.stop_time. For the paper's leg λmin(H) = 2.80 kg.m² (the knee's reflected motor
  inertia n² Im dominates), so a 1 s pulse may be up to 2.8e4 N.m.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from testbench.fields import Checker, show

RAD_PER_SUBSTEP = 1.0
#: the Leg FMU's internal_step start value (plant_models/leg/fmu_spec.py; the test reads the
#: built FMU's model description and compares)
FMU_INTERNAL_STEP_S = 1e-4
KNEE_ANGLES = 72  # grid of θ2 over a turn for λmin(H); H varies as cos θ2, sin θ2 only


def rate_limit(plant_params: Mapping[str, object]) -> float:
    """rad/s: the largest start rate the FMU's RK4 represents (module docstring)."""
    h = plant_params.get("internal_step", FMU_INTERNAL_STEP_S)
    h = float(h) if isinstance(h, (int, float)) and not isinstance(h, bool) and h > 0 \
        else FMU_INTERNAL_STEP_S
    return RAD_PER_SUBSTEP / h


def least_inertia(plant_params: Mapping[str, object]) -> float | None:
    """kg.m²: min over θ2 of the smallest eigenvalue of the mass matrix H(θ2), read from the
    generated Jacobian (d θ̈ / d (d1, d2) = H⁻¹); None if the parameters give no finite H."""
    import numpy as np

    from plant_models.leg import derive
    from plant_models.leg import leg_numeric as gen

    phys = {k: v for k, v in plant_params.items() if k in derive.PARAMS}
    try:
        p = derive._pvec(phys)
        worst = math.inf
        for k in range(KNEE_ANGLES):
            th2 = 2 * math.pi * k / KNEE_ANGLES
            _, ju = gen.jacobians((math.pi / 2, th2, 0.0, 0.0), (0.0, 0.0, 0.0), p)
            hinv = np.array(ju, dtype=float)[2:, 1:]
            top = float(np.linalg.eigvalsh((hinv + hinv.T) / 2).max())
            worst = min(worst, 1.0 / top) if top > 0 else worst
    except (ArithmeticError, ValueError, TypeError):
        return None
    return worst if math.isfinite(worst) else None


def _acting_time(d, stop_time: float) -> float:
    """s: how long the disturbance pushes one way (module docstring)."""
    until_stop = max(stop_time - d.start, 0.0)
    t = d.duration if d.duration is not None and d.shape in ("pulse", "ramp") else until_stop
    if d.shape == "sine":
        t = min(t if d.duration is None else d.duration, 0.5 / d.frequency_hz)
    return t


def check_leg(c: Checker, plant_params: Mapping[str, object], initial,
              disturbances: Sequence, stop_time: float | None,
              index: Sequence[int] | None = None) -> None:
    """Report each start value and disturbance beyond its bound to ``c``."""
    w_max = rate_limit(plant_params)
    why = (f"|rate| <= {w_max:g} rad/s (one radian per RK4 sub-step of the plant FMU, "
           f"internal_step {RAD_PER_SUBSTEP / w_max:g} s)")
    for key in ("omega1", "omega2"):
        v = getattr(initial, key)
        if abs(v) > w_max:
            c.bad(f"initial.{key}", why, show(v))
    for key in ("omega1_0", "omega2_0", "theta1_0", "theta2_0"):
        v = plant_params.get(key)
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        if key.startswith("omega") and abs(v) > w_max:
            c.bad(f"plant.{key}", why, show(v))
        elif key.startswith("theta") and abs(v) > math.pi:
            c.bad(f"plant.{key}", "an angle within ±pi rad (half a turn either way: beyond, "
                  "it is the same pose)", show(v))
    if stop_time is None or not disturbances:
        return
    j_min = least_inertia(plant_params)
    if j_min is None:
        return  # the plant parameters are reported bad elsewhere (no equilibrium)
    for n, d in enumerate(disturbances):
        i = index[n] if index is not None else n
        key = "std" if d.shape == "noise" else "amplitude"
        size = d.std if d.shape == "noise" else d.amplitude
        t = _acting_time(d, stop_time)
        if t <= 0 or size is None:
            continue
        limit = j_min * w_max / t
        if abs(size) > limit:
            c.bad(f"disturbance[{i}].{key}", f"a torque of at most {limit:.3g} N.m acting for "
                  f"{t:g} s (an angular impulse that leaves the leg, from rest, within "
                  f"{why}; least inertia {j_min:.3g} kg.m2)", show(size))


def check(c: Checker, plant_params: Mapping[str, object], own: Mapping[str, object],
          disturbances: Sequence, stop_time: float | None) -> None:
    """The leg rig's ``check`` hook (testbench/rig.py): :func:`check_leg` on its
    ``[initial]`` section, when the scenario has one."""
    if "initial" in own:
        check_leg(c, plant_params, own["initial"], disturbances, stop_time)
