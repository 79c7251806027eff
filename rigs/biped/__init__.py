"""The biped's rig: wiring (assemble), Poincaré map, gait optimisation, plots, review.
Registered as ``biped`` in the entry-point group ``testbench.rigs`` (pyproject.toml); a
scenario says ``[run] rig = "biped"``; its own sections are ``[walk]``, ``[poincare]`` and
``[optimize]``, each read once and checked by the loader (rigs/biped/sections.py, ``parse``)."""

from __future__ import annotations

from pathlib import PurePath
from typing import Any

from testbench.rig import Rig

SECTIONS = ("walk", "poincare", "optimize")


def _claims(raw: dict[str, Any]) -> bool:
    """A scenario without ``[run] rig`` is the biped's when it has one of the biped's sections
    or its plant is Biped.fmu."""
    run = raw.get("run") if isinstance(raw.get("run"), dict) else {}
    plant = run.get("plant") if isinstance(run.get("plant"), str) else ""
    kind, _, target = plant.partition(":")
    return any(s in raw for s in SECTIONS) or (kind == "fmu"
                                               and PurePath(target).stem == "Biped")


RIG = Rig(
    name="biped",
    assemble="rigs.biped.assemble:assemble_biped",
    sections=SECTIONS,
    parse="rigs.biped.sections:parse",
    claims=_claims,
    verbs={
        "poincare": ("rigs.biped.poincare", "add_parser", "biped: Poincaré map λ(ω1⁻), fixed "
                     "points, stability"),
        "biped-plots": ("rigs.biped.plots", "add_parser", "biped: limit cycle and θ, u plots "
                        "from a log"),
        "optimize-gait": ("rigs.biped.optimize_gait", "add_parser", "biped: minimise the step "
                          "energy over the output coefficients (eqs. 22-24) under c1-c4"),
    },
    review="rigs.biped.review",
)
