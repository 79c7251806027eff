"""From a Scenario to a runnable leg system: plant, encoders, controller, wiring, schedule.

The leg system, in Gauss-Seidel order::

    encoder  (plant.theta1, plant.theta2 at t_k -> quantised angles)
    controller (encoder angles -> tau)
    plant    (tau_knee <- controller.tau; d1, d2 <- scenario; -> state at t_{k+1})

On a ``serial:`` plant the real encoders quantise, so the encoder model is left out.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

from hil.leg_plant import build_plant, physical as _physical

from testbench.algorithm import Algorithm
from testbench.component import FunctionComponent
from testbench.assembly import Assembly, run_metadata
from testbench.criteria import check_signals, evaluate
from testbench.registry import ControllerContext, resolve
from testbench.errors import InputError, Problem
from testbench.observer import RunInfo, recording_problem
from testbench.scenario import Scenario
from rigs.leg.equilibrium import equilibrium as leg_equilibrium
from rigs.leg.sensors import Encoders
from testbench.system import COMPONENT_EXPECTED, System, component_problem

STATE_PARAMS = ("theta1_0", "theta2_0", "omega1_0", "omega2_0")
LEG_CONTROLLER_PORTS = (("theta1", "theta2"), ("tau",))  # what the wiring below connects


def _never_stepped(t_s, u):
    raise AssertionError("a checked controller's stand-in is never run (testbench validate)")


def _criteria(asm: Assembly, recorder, faulted: bool):
    """The scenario's criteria around the leg's equilibrium; on a HIL run also what the
    real-time clock held (testbench/criteria_realtime.py)."""
    sc = asm.scenario
    results = evaluate(sc.criteria, recorder, asm.equilibrium, sc.disturbances, faulted)
    limits = getattr(asm.clock, "limits", None)
    if limits is not None and asm.clock.started:
        from testbench.criteria_realtime import evaluate_realtime

        source = asm.system.component("plant").cfg.path
        results += evaluate_realtime(limits, asm.clock.figures() | {
            "steps": asm.clock.steps}, source)
    return results


def linear_growth(asm: Assembly) -> float | None:
    """The loop's growth rate on this run's leg (``controllers/linear_loop.py``), rad/s; the
    Monte Carlo diagnosis of each sample (testbench/montecarlo.py, through the rig)."""
    from controllers.linear_loop import growth_rate

    if "plant.theta1" not in asm.equilibrium:
        return None
    rate = growth_rate(asm.system.component("controller"), asm.equilibrium["plant.theta1"],
                       _physical(asm.scenario.plant_params))
    return None if rate is None else round(rate, 6)


def assemble(sc: Scenario, hil: str | None = None,
             design_params: dict[str, float] | None = None, check_only: bool = False
             ) -> Assembly:
    """Build the system; every problem found here is bad input (exit 2).

    ``check_only`` (``testbench validate``): a controller whose factory offers ``check``
    (``controllers/lqr.py``, ``mu.py``) has its parameters checked without its design being
    built (python-control is then never imported); a stand-in with the leg controller's
    ports takes its place in the System, which is never run.

    ``design_params``: the plant parameters the controller is told (its
    ``ControllerContext.plant_params``, what a model-based controller such as the LQR designs
    on); default ``sc.plant_params``, the ones the FMU runs with. A robustness test
    (testbench/montecarlo.py) perturbs the FMU by ``--set plant.P=...`` and passes the
    nominal parameters here, so the controller does not learn the perturbation. The plant's
    initial state and the criteria's equilibrium always come from ``sc.plant_params``: the
    perturbed leg starts balanced at its own equilibrium and must return to it.
    """
    run = sc.run
    theta1o = math.radians(run.theta1o_deg)
    try:  # the simulated leg's own equilibrium, from the [plant] values (after --set)
        eq = leg_equilibrium(theta1o, sc.plant_params)
        th2o, teq = eq.theta2o, eq.teq
    except ValueError as e:  # the angle, or the [plant] values it is reached with
        from plant_models.leg.derive import PARAMS

        changed = [f"plant.{k}" for k, v in sc.plant_params.items()
                   if k in PARAMS and v != PARAMS[k]]
        raise InputError(Problem(sc.path, ", ".join(["run.theta1o_deg", *changed]),
                                 "an angle with an equilibrium" + (" on this leg" if changed
                                                                   else ""),
                                 f"{run.theta1o_deg} ({e})")) from None
    told = dict(sc.plant_params if design_params is None else design_params)
    ctx = ControllerContext("controller", run.dt_ns * sc.controller.divider * 1e-9, told,
                            sc.path, {"theta1o": theta1o})
    try:
        factory = resolve(sc.controller.type, sc.path)
        check = getattr(factory, "check", None) if check_only else None
        if check is not None:
            check(ctx, dict(sc.controller.params))
            controller = FunctionComponent("controller", LEG_CONTROLLER_PORTS[0],
                                           LEG_CONTROLLER_PORTS[1], _never_stepped)
        else:
            controller = factory(ctx, dict(sc.controller.params))
    except InputError as e:
        # a field given by --set is reported against "--set", as load_scenario does
        set_keys = {s.partition("=")[0].strip() for s in sc.sets}
        raise InputError([replace(p, file="--set") if p.field in set_keys else p
                          for p in e.problems]) from None
    except Exception as e:  # a user's factory failing is still a scenario problem
        period = (f"{ctx.dt_s:g} s, run.step {run.step:g} s x {sc.controller.divider}"
                  if sc.controller.divider > 1 else f"{ctx.dt_s:g} s = run.step")
        msg = " ".join(str(e).split()) or "no message"  # one line, whatever the library wrote
        raise InputError(Problem(sc.path, "controller", f"a controller built by "
                                 f"{sc.controller.type} (controller period {period})",
                                 f"{type(e).__name__}: {msg[:300]}")) from None
    not_one = component_problem(controller)
    if not_one is not None:
        typed_by = "--set" if any(s.partition("=")[0].strip() == "controller.type"
                                  for s in sc.sets) else sc.path
        raise InputError(Problem(typed_by, "controller.type", f"a factory that returns "
                                 f"{COMPONENT_EXPECTED}", f"{sc.controller.type} returned "
                                 f"{not_one}"))
    plant = build_plant(sc, theta1o, th2o, hil)
    components = []
    connections = []
    clock = None
    if run.plant_kind == "serial":  # real time; the clock's per-step figures are logged
        from testbench.realtime import ClockStats, RealtimeClock

        from testbench.realtime_gap import GapStepper

        cfg = plant.cfg  # the limits: the profile the host calibration picks at clock start
        clock = RealtimeClock(run.dt_ns, run.n_steps, cfg.strict.overrun_limit, cfg.spin_us,
                              cpu=cfg.cpu, policy=cfg.overrun_policy,
                              skip_limit=cfg.strict.skip_limit, host=cfg.host_policy())
        components.append(ClockStats(clock))
        clock.on_limits.append(plant.take_limits)  # the profile's link watchdog, if it has one
        if run.engine == "native":  # its step by its compiled block, one call a period
            from testbench.native_step import compiled_step

            controller = compiled_step(controller) or controller
        controller = GapStepper(controller)  # stepped over the periods a skip jumps
    if run.plant_kind == "fmu":
        s = sc.sensors
        components.append(Encoders("encoder", (s.theta1_resolution, s.theta2_resolution),
                                   (s.theta1_noise_std, s.theta2_noise_std), s.seed))
        connections += ["plant.theta1 -> encoder.theta1", "plant.theta2 -> encoder.theta2",
                        "encoder.theta1 -> controller.theta1",
                        "encoder.theta2 -> controller.theta2"]
    else:
        connections += ["plant.theta1 -> controller.theta1", "plant.theta2 -> controller.theta2"]
    components += [controller, plant]
    connections.append("controller.tau -> plant.tau_knee")
    externals = [f"plant.{i}" for i in sc.plant_inputs]
    system = System(components, connections, externals, source=sc.path)
    equilibrium = eq.signals()  # angles (rad) and the knee torque Teq(p) (N·m)
    problems = check_signals(sc.criteria, system.signal_names, equilibrium, sc.path)
    set_keys = {s.partition("=")[0].strip() for s in sc.sets}
    too_long = recording_problem(run.n_steps, system.size, run.dt_ns, "--set" if set_keys
                                 & {"run.stop_time", "run.step"} else sc.path)
    problems += [too_long] if too_long else []
    if problems:
        raise InputError(problems)
    dividers = {"controller": sc.controller.divider, "encoder": sc.controller.divider}
    algorithm = Algorithm(system, run.dt_ns, run.algorithm, dividers, run.engine)
    schedule = sc.schedule()
    table = schedule.stream(run.dt_ns, run.n_steps)  # a chunk at a time: any run length
    edges = schedule.events(run.dt_ns, run.n_steps)
    # validate's system is never run: no log, so no provenance (a git subprocess) to gather
    md = {} if check_only else leg_metadata(sc, plant, th2o, teq)
    if design_params is not None:
        md["controller.design_params"] = json.dumps(told, sort_keys=True)
    info = RunInfo(sc.path, run.dt_ns, run.stop_ns, md,
                   ((Path(sc.path).name, sc.source),))
    return Assembly(sc, system, algorithm, table, edges, info, equilibrium, clock,
                    criteria=_criteria, data={"teq": teq})


def leg_metadata(sc: Scenario, plant, th2o: float, teq: float) -> dict[str, str]:
    """The generic run metadata (testbench/assembly.py) with the leg's equilibrium."""
    return run_metadata(sc, plant, {
        "equilibrium.theta1o": repr(math.radians(getattr(sc.run, "theta1o_deg", math.nan))),
        "equilibrium.theta2o": repr(th2o),
        "equilibrium.teq": repr(teq),
    })
