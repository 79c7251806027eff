"""The biped's rig: wiring (assemble), Poincaré map, gait optimisation, plots, review.
Registered as ``biped`` in the entry-point group ``testbench.rigs`` (pyproject.toml); a
scenario says ``[run] rig = "biped"``; its own sections are ``[walk]``, ``[poincare]`` and
``[optimize]``, each read once by the loader (:func:`parse`) and checked where it is used."""

from __future__ import annotations

from pathlib import PurePath
from typing import Any

from testbench.fields import Checker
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


def parse(raw: dict[str, Any], c: Checker) -> dict[str, Any]:
    """The biped's sections as given (``--set`` applied): each is checked by its user
    (assemble.load_walk, poincare.load_setup, optimize_gait.load), which reads it from here."""
    out = {}
    for s in SECTIONS:
        t = raw.get(s, {})
        if not isinstance(t, dict):
            c.bad(s, "a table", repr(t))
            t = {}
        out[s] = dict(t)
    return out


RIG = Rig(
    name="biped",
    assemble="rigs.biped.assemble:assemble_biped",
    sections=SECTIONS,
    parse="rigs.biped:parse",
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
