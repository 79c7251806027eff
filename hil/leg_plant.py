"""The leg's plant component for a scenario's plant URL: the drive/encoder board over a
serial link (hil/component.py, hil/odrive.py) or Leg.fmu, started at the scenario's
equilibrium plus its [initial] offsets. Used by the leg rig's wiring (rigs/leg/assemble.py)
and by the board emulator (hil/emulator.py), which runs the FMU the scenario simulates."""

from __future__ import annotations

import math

from plant_models.leg.linear import physical  # noqa: F401  (re-exported: hil/emulator.py)
from testbench.fmu import FmuComponent
from testbench.scenario import Scenario




def build_plant(sc: Scenario, theta1o: float, th2o: float, hil: str | None = None):
    """The plant component named ``plant`` for the scenario's plant URL. A ``serial:`` plant
    is the drive/encoder board (hil/component.py) configured by the HIL file ``hil``
    (default hil/leg.toml); a link too slow for the step size is bad input."""
    run = sc.run
    if run.plant_kind == "serial":
        from hil.component import HilPlant, check_link_budget
        from hil.config import load_hil

        cfg = load_hil(hil)
        check_link_budget(cfg, run.dt_ns * 1e-9, sc.path)
        if cfg.protocol == "odrive":
            from hil.odrive import OdrivePlant

            return OdrivePlant("plant", run.plant_target, cfg,
                               inputs=("tau_knee", *sc.plant_inputs))
        return HilPlant("plant", run.plant_target, cfg, inputs=("tau_knee", *sc.plant_inputs))
    params = dict(sc.plant_params)
    ini = sc.initial
    start = {"theta1_0": theta1o + math.radians(ini.theta1_deg),
             "theta2_0": th2o + math.radians(ini.theta2_deg),
             "omega1_0": ini.omega1, "omega2_0": ini.omega2}
    for k, v in start.items():
        params.setdefault(k, v)  # an explicit [plant] theta1_0 wins over [initial]
    return FmuComponent("plant", run.plant_path, params,
                        inputs=("tau_knee", *sc.plant_inputs),
                        outputs=("theta1", "theta2", "omega1", "omega2", "com_x"))
