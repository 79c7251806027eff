"""A third rig, outside the project's packages: the Van der Pol oscillator (the Modelica
Reference FMU VanDerPol.fmu, FMI 2) watched by a Python controller, with a section of its
own and a criterion of its own. It is not installed: a scenario names it by import path,
``[run] rig = "rigs_vdp:RIG"`` (testbench/rig.py), with this folder's parent on the path.

``[vdp]``: ``mu`` (the FMU's parameter, default 1), ``amplitude`` (the limit cycle's expected
amplitude of x0, default 2.0: for the Van der Pol equation the limit cycle's amplitude tends
to 2 as mu -> 0 and is 2.0086 at mu = 1, Strogatz, Nonlinear Dynamics and Chaos, §7.6),
``tol`` (default 0.05: above the 0.0086 that mu = 1 adds and the O(h) the FMU's fixed-step
Euler adds, 0.028 at 1 ms; far below the amplitude)
and ``window_s`` (default 10: the last seconds over which the amplitude is measured).
The controller ``rigs_vdp:make_radius`` outputs r = hypot(x0, x1) of its inputs; the rig's
criterion ``limit_cycle_amplitude`` is |max |x0| over the window - amplitude| <= tol.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from testbench import Algorithm, Assembly, FmuComponent, InputError, RunInfo, System
from testbench.criteria import CriterionResult, evaluate
from testbench.fields import Checker
from testbench.registry import ControllerContext, resolve
from testbench.rig import Rig

KEYS = ("mu", "amplitude", "tol", "window_s")


class Radius:
    """r = hypot(x0, x1): the distance of the state from the origin, every step."""

    inputs = ("x0", "x1")
    outputs = ("r",)

    def __init__(self, name: str):
        self.name = name
        self._y = np.zeros(1)

    def start(self, t0_ns: int) -> np.ndarray:
        return self._y

    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        self._y[0] = math.hypot(float(u[0]), float(u[1]))
        return self._y

    def safe_stop(self) -> None:
        self._y[0] = 0.0

    def close(self) -> None:
        pass


def make_radius(ctx: ControllerContext, params: dict) -> Radius:
    if params:
        raise InputError([ctx.bad(k, "no parameters", k) for k in params])
    return Radius(ctx.name)


def parse(raw: dict[str, Any], c: Checker) -> dict[str, Any] | None:
    t = c.table(raw.get("vdp", {}), "vdp", KEYS)
    v = {"mu": t.number("mu", 1.0, gt=0.0), "amplitude": t.number("amplitude", 2.0, gt=0.0),
         "tol": t.number("tol", 0.05, gt=0.0), "window_s": t.number("window_s", 10.0, gt=0.0)}
    return None if None in v.values() else {"vdp": v}


def _criteria(asm: Assembly, recorder, faulted: bool) -> list:
    """The scenario's [[criteria]], then the rig's own: the limit cycle's amplitude."""
    sc, v = asm.scenario, asm.scenario.sections["vdp"]
    out = list(evaluate(sc.criteria, recorder, asm.equilibrium, sc.disturbances, faulted))
    t = np.asarray(recorder.t)
    x0 = np.asarray(recorder["plant.x0"])
    last = t >= t[-1] - v["window_s"]
    peak = float(np.max(np.abs(x0[last])))
    err = abs(peak - v["amplitude"])
    out.append(CriterionResult("limit_cycle_amplitude", bool(err <= v["tol"]), peak,
                               v["amplitude"], f"max |plant.x0| over the last {v['window_s']:g}"
                               f" s = {peak:.4f} (expected {v['amplitude']:g} ± {v['tol']:g})"))
    return out


def assemble(sc, hil: str | None = None, design_params=None) -> Assembly:
    if hil:
        raise InputError("--hil: the vdp rig has no serial plant")
    if sc.run.plant_kind != "fmu":
        raise InputError(f"{sc.path}: run.plant: expected an fmu: plant, got {sc.run.plant!r}")
    v = sc.sections["vdp"]
    run = sc.run
    plant = FmuComponent("plant", run.plant_path, {**sc.plant_params, "mu": v["mu"]})
    ctx = ControllerContext("controller", run.dt_ns * sc.controller.divider * 1e-9,
                            dict(sc.plant_params), sc.path)
    controller = resolve(sc.controller.type, sc.path)(ctx, dict(sc.controller.params))
    system = System([plant, controller], ["plant.x0 -> controller.x0",
                                          "plant.x1 -> controller.x1"], source=sc.path)
    algorithm = Algorithm(system, run.dt_ns, run.algorithm,
                          {"controller": sc.controller.divider})
    info = RunInfo(sc.path, run.dt_ns, run.stop_ns, {"scenario": sc.path, "rig": "vdp"},
                   ((Path(sc.path).name, sc.source),))
    return Assembly(sc, system, algorithm, None, [], info,
                    equilibrium={"plant.x0": 0.0, "plant.x1": 0.0}, criteria=_criteria)


RIG = Rig(name="vdp", assemble="rigs_vdp:assemble", sections=("vdp",), parse="rigs_vdp:parse")
