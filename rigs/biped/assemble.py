"""From a biped Scenario to a runnable walking system (``testbench run`` on a biped scenario).

The biped system, in Gauss-Seidel order::

    controller (hzd: plant angles [and, simulation only, velocities] -> u1, u2)
    plant      (Biped.fmu: u1, u2 -> state, impact outputs at t_{k+1})

A scenario is a biped one when it says ``[run] rig = "biped"`` (or has a biped section, or
Biped.fmu as its plant: rigs/biped/__init__.py). Its ``[walk]`` section, read once by the
scenario loader and checked there (rigs/biped/sections.py; ``sc.walk``):

- ``omega_start`` (rad/s, default 1.9): the run starts at Δ(σ(omega_start)), i.e. just after
  an impact with ω1⁻ = omega_start (off the fixed point ≈ 1.60 rad/s: a perturbed start);
- ``theta3_offset`` (rad, default 0): added to the torso angle of that start (off Z);
- ``steps`` (default 20): impacts the run must reach;
- ``tol`` (rad/s, default 1e-3): |ω1⁻ at the last impact − ω*| must be at most this. ω* is
  found independently after the run: the root of λ(ω) − ω (rigs/biped/poincare.py, one step
  from Δ(σ(ω)) on the master, brentq to 1e-6) within ``bracket`` (default [1.4, 1.8]).
  1e-3 rad/s: λ′ ≈ 0.55, so 20 steps shrink a 0.3 rad/s start error to ~1e-5; the observer
  and the sampled controller move ω* by ~4e-5 (plant/observer) — the tolerance sits a
  decade above both and far below the start error.

Each impact is an ``/events`` event (kind ``impact``, source ``plant``, at the located impact
time) with data {step, t, omega1_minus, force_ratio, swing_foot_vz}, emitted by
:class:`ImpactEvents`, an observer that ``testbench run`` adds from ``Assembly.extra_observers``.
[[criteria]] of the shared kinds (no_fault, peak_torque on controller.u1 …) are evaluated too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from plant_models.biped import derive

from testbench.algorithm import Algorithm
from testbench.assembly import Assembly, run_metadata
from testbench.criteria import CriterionResult, check_signals, evaluate
from testbench.errors import InputError, Problem
from testbench.fmu import FmuComponent
from testbench.observer import Event, RunInfo
from testbench.registry import ControllerContext, resolve
from testbench.scenario import Scenario
from testbench.system import System

STATES = ("theta1", "theta2", "theta3", "omega1", "omega2", "omega3")
IMPACT_OUTPUTS = ("impacts", "t_impact", "omega1_minus", "force_ratio", "swing_foot_vz")


@dataclass(frozen=True)
class Walk:
    omega_start: float = 1.9
    theta3_offset: float = 0.0
    steps: int = 20
    tol: float = 1e-3
    bracket: tuple[float, float] = (1.4, 1.8)


def is_biped(sc: Scenario) -> bool:
    return sc.run.rig == "biped"


def load_walk(sc: Scenario) -> Walk:
    """The [walk] section as the loader checked it (rigs/biped/sections.py), with defaults."""
    return Walk(**sc.sections.get("walk", {}))


class ImpactEvents:
    """Observer: one ``impact`` event per increment of ``plant.impacts``, sent to ``sinks``
    (the other observers of the run) and kept in ``events``."""

    def __init__(self, sinks):
        self.sinks = list(sinks)
        self.events: list[Event] = []

    def on_start(self, system, info, bus):
        sl = system.slot
        self._i = [sl[f"plant.{n}"] for n in IMPACT_OUTPUTS]
        self._n = bus[self._i[0]]

    def on_step(self, k, t_ns, bus):
        n = bus[self._i[0]]
        if n == self._n:
            return
        self._n = n
        _, t, wm, fr, vz = (float(bus[i]) for i in self._i)
        ev = Event(int(round(t * 1e9)), "impact", "plant",
                   f"impact {int(n)} at t = {t:.6f} s: omega1- = {wm:.5f} rad/s",
                   {"step": int(n), "t": t, "omega1_minus": wm, "force_ratio": fr,
                    "swing_foot_vz": vz})
        self.events.append(ev)
        for s in self.sinks:
            s.on_event(ev)

    def on_event(self, event):
        pass

    def on_stop(self, summary):
        pass


def impact_sequence(rec) -> tuple[np.ndarray, np.ndarray]:
    """(t_impact, ω1⁻) of each impact in a recording (Recorder or logread channel)."""
    n = np.asarray(rec["plant.impacts"])
    idx = np.flatnonzero(np.diff(n) > 0) + 1
    return np.asarray(rec["plant.t_impact"])[idx], np.asarray(rec["plant.omega1_minus"])[idx]


def fixed_point(sc: Scenario, walk: Walk) -> float:
    """ω*: root of λ(ω) − ω on the master (poincare.one_step) inside walk.bracket."""
    from scipy.optimize import brentq

    from rigs.biped.poincare import Setup, lam

    theta1d = float(sc.plant_params.get("theta1d", math.pi / 8))
    ctl = dict(sc.controller.params)
    s = Setup(sc.run.plant_path, dict(sc.plant_params), sc.controller.type, ctl, sc.run.dt_ns,
              sc.controller.divider, theta1d, float(ctl.get("theta3d", math.pi / 6)),
              source=sc.path)

    def f(w):
        v = lam(s, w)
        return math.nan if v is None else v - w

    lo, hi = walk.bracket
    if not f(lo) * f(hi) < 0:  # NaN (lambda undefined) or no sign change
        raise ValueError(f"lambda - omega has no sign change on [{lo}, {hi}]")
    return brentq(f, lo, hi, xtol=1e-6)


def _criteria(asm: Assembly, recorder, faulted: bool) -> list[CriterionResult]:
    """The scenario's criteria, then walks_steps and omega1_converges (the [walk] checks)."""
    out = list(evaluate(asm.scenario.criteria, recorder, {}, (), faulted))
    t, wm = impact_sequence(recorder)
    w = asm.data["walk"]
    out.append(CriterionResult("walks_steps", len(wm) >= w.steps, float(len(wm)),
                               float(w.steps), f"{len(wm)} impacts (need {w.steps})"))
    if len(wm) == 0:
        out.append(CriterionResult("omega1_converges", False, None, w.tol, "no impact"))
        return out
    try:
        ws = fixed_point(asm.scenario, w)
    except (ValueError, RuntimeError) as e:
        out.append(CriterionResult("omega1_converges", False, None, w.tol,
                                   f"no fixed point of lambda in {list(w.bracket)}: {e}"))
        return out
    err = abs(float(wm[-1]) - ws)
    out.append(CriterionResult(
        "omega1_converges", bool(err <= w.tol and len(wm) >= w.steps), err, w.tol,
        f"|omega1-[{len(wm)}] - omega*| = {err:.2e} rad/s (omega* = {ws:.5f}, "
        f"start error {abs(float(wm[0]) - ws):.3f})"))
    return out


def assemble_biped(sc: Scenario, hil: str | None = None,
                   design_params: dict[str, float] | None = None) -> Assembly:
    """The biped's system; ``hil`` and ``design_params`` are refused (no hardware, and the
    controller is designed on the parameters the FMU runs)."""
    run = sc.run
    if hil:
        raise InputError("--hil: the biped has no serial plant")
    if design_params is not None:
        raise InputError(Problem(sc.path, "controller.type", "a leg controller (the biped's "
                                 "assembly cannot keep its controller on the nominal "
                                 "parameters yet; --design perturbed runs it)",
                                 repr(sc.controller.type)))
    if run.plant_kind != "fmu":
        raise InputError(Problem(sc.path, "run.plant", "an fmu:PATH plant (the biped has no "
                                 "hardware)", repr(run.plant)))
    walk = load_walk(sc)
    theta1d = float(sc.plant_params.get("theta1d", math.pi / 8))
    theta3d = float(sc.controller.params.get("theta3d", math.pi / 6))
    phys = {k: float(v) for k, v in sc.plant_params.items() if k in derive.PARAMS}
    xp = derive.impact(derive.sigma(walk.omega_start, theta1d, theta3d), phys)["x_plus"]
    xp[2] += walk.theta3_offset
    params = dict(sc.plant_params)
    for n, v in zip(STATES, xp):
        params.setdefault(f"{n}_0", float(v))  # an explicit [plant] theta1_0 wins
    ctx = ControllerContext("controller", run.dt_ns * sc.controller.divider * 1e-9,
                            {**sc.plant_params, "theta1d": theta1d}, sc.path)
    controller = resolve(sc.controller.type, sc.path)(ctx, dict(sc.controller.params))
    plant = FmuComponent("plant", run.plant_path, params, inputs=("u1", "u2"),
                         outputs=(*STATES, *IMPACT_OUTPUTS))
    conns = [f"plant.{n} -> controller.{n}" for n in controller.inputs]
    conns += ["controller.u1 -> plant.u1", "controller.u2 -> plant.u2"]
    system = System([controller, plant], conns, source=sc.path)
    problems = check_signals(sc.criteria, system.signal_names, {}, sc.path)
    if problems:
        raise InputError(problems)
    if sc.disturbances:
        raise InputError(Problem(sc.path, "disturbance", "no [[disturbance]] (the biped FMU "
                                 "has no disturbance inputs)", f"{len(sc.disturbances)} given"))
    algorithm = Algorithm(system, run.dt_ns, run.algorithm, {"controller": sc.controller.divider},
                          run.engine)
    md = run_metadata(sc, plant)
    md.update({f"walk.{k}": str(v) for k, v in vars(walk).items()})
    md["initial_state"] = " ".join(repr(float(v)) for v in xp)
    info = RunInfo(sc.path, run.dt_ns, run.stop_ns, md, ((Path(sc.path).name, sc.source),))
    return Assembly(sc, system, algorithm, None, [], info, criteria=_criteria,
                    observers=lambda observers: [ImpactEvents(observers)], data={"walk": walk})
