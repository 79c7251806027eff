"""The one-legged robot's rig: wiring (assemble), encoders (sensors), its scenario keys
(sections), studies (analyze*), HIL and synthesis verbs. Registered as ``leg`` in the
entry-point group ``testbench.rigs`` (pyproject.toml); a scenario says ``[run] rig = "leg"``."""

from __future__ import annotations

from pathlib import PurePath
from typing import Any

from plant_models.leg import PHYSICAL
from testbench.rig import MonteCarlo, Rig


def _claims(raw: dict[str, Any]) -> bool:
    """A scenario without ``[run] rig`` is the leg's when it uses the leg's own keys or its
    plant is Leg.fmu or the drive board (``serial:``)."""
    run = raw.get("run") if isinstance(raw.get("run"), dict) else {}
    plant = run.get("plant") if isinstance(run.get("plant"), str) else ""
    kind, _, target = plant.partition(":")
    return ("initial" in raw or "sensors" in raw or "theta1o_deg" in run or kind == "serial"
            or (kind == "fmu" and PurePath(target).stem == "Leg"))


RIG = Rig(
    name="leg",
    assemble="rigs.leg.assemble:assemble",
    run_keys=("theta1o_deg",),
    sections=("initial", "sensors"),
    parse="rigs.leg.sections:parse",
    check="rigs.leg.bounds:check",
    plant_inputs=("d1", "d2"),
    claims=_claims,
    verbs={
        "emulate": ("hil.commands", "add_parsers", "serve the drive/encoder board protocol on "
                    "a pty, with the plant FMU behind it in real time"),
        "hil": ("hil.commands", "add_parsers", "HIL set-up commands"),
        "analyze": ("rigs.leg.analyze", "add_parser", "linearise a plant at an equilibrium: "
                    "poles, zeros, limits (paper §2–3)"),
        "synth": ("controllers.mu_synthesis", "add_parser", "μ-synthesis (D-K iteration) of "
                  "the leg controller (paper §4–5, Fig. 3)"),
        "identify": ("rigs.leg.identify_cli", "add_parser", "estimate the leg's physical "
                     "parameters from a run log (scenarios/leg_identify.toml)"),
    },
    sweep="rigs.leg.assemble:linear_growth",
    nominal_design=True,
    # not perturbed: the FMU's start values and solver step; fallen: 90° off its equilibrium
    montecarlo=MonteCarlo(params=PHYSICAL, fixed=("theta1_0", "theta2_0", "omega1_0",
                                                  "omega2_0", "internal_step"),
                          angles=("plant.theta1", "plant.theta2"), fall_deg=90.0),
    criteria_defaults={"peak_torque": {"signal": "plant.tau_knee"}},
)
