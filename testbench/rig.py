"""Rigs: a robot's scenario sections, its wiring, its CLI verbs and review extensions.

The master knows no robot. A rig is a small :class:`Rig` object that a package registers
under the entry-point group ``testbench.rigs`` (pyproject.toml of the package that holds it):

.. code-block:: toml

    [project.entry-points."testbench.rigs"]
    leg = "rigs.leg:RIG"

A scenario names its rig in ``[run] rig = "leg"``; a registered name, or ``"module:object"``
for a rig that is not installed (e.g. one that lives beside its tests). A scenario without
``rig`` is given to the one registered rig that :attr:`Rig.claims` it (by its sections or its
plant); none or several is bad input, and the error lists the rigs. A file with a
``[components]`` table is in the general form and has no rig.

What a rig gives the loader (testbench/scenario.py): ``run_keys`` (its keys in ``[run]``),
``sections`` (its own sections, each parsed once, with ``--set`` applied once, by a function
of the :class:`~testbench.fields.Table`), ``plant_inputs`` (the plant inputs a
``[[disturbance]]`` may drive), ``criteria_defaults`` (defaults of ``[[criteria]]`` keys,
e.g. the leg's ``peak_torque`` signal; also the default of an old log's ``review --plot``).
What it gives the sweeps: ``sweep`` (a linear diagnosis of each sample), ``nominal_design``,
``montecarlo`` (:class:`MonteCarlo`). What it gives the CLI: ``assemble`` (the scenario's
components and connections, built: an :class:`~testbench.assembly.Assembly`, which
``validate --expand`` writes out in the general form), ``verbs`` and ``review`` (its review
extension: testbench/log/review.py ``extensions``).
Every callable is named by its import path, so reading the registry imports no study.
"""

from __future__ import annotations

import functools
import importlib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from .entry_points import entry_points
from .errors import InputError, Problem

GROUP = "testbench.rigs"


@dataclass(frozen=True)
class MonteCarlo:
    """What ``testbench montecarlo`` needs to know of a rig's plant (testbench/montecarlo.py):
    the parameters it perturbs unless ``--params`` names others, the FMU Real parameters it
    never perturbs (start values, solver settings), the signals it measures against the
    rig's equilibrium (max and final deviation, °) and the deviation past which the robot has
    fallen (°; a fall is reported apart from a missed criterion)."""

    params: tuple[str, ...] = ()
    fixed: tuple[str, ...] = ()
    angles: tuple[str, ...] = ()
    fall_deg: float = math.inf


@dataclass(frozen=True)
class Rig:
    """One robot's wing of the testbench (see the module docstring)."""

    name: str
    assemble: str  # "module:function" (scenario, hil=None, design_params=None) -> Assembly
    run_keys: tuple[str, ...] = ()  # its keys in [run], parsed by `parse`
    sections: tuple[str, ...] = ()  # its own sections (beyond run, plant, controller, ...)
    parse: str | None = None  # "module:function" (raw, checker) -> {section: value}
    check: str | None = None  # "module:function" (checker, plant, own, disturbances, stop):
    # bounds on the values as loaded (start values, amplitudes), reported to the checker
    plant_inputs: tuple[str, ...] = ()  # plant inputs a [[disturbance]] may drive
    claims: Callable[[dict[str, Any]], bool] | None = None  # a scenario without [run] rig
    verbs: Mapping[str, tuple[str, str, str]] = field(default_factory=dict)
    # verb -> (module, its function adding the verb's parsers, summary for --help)
    review: str | None = None  # "module:object" of its review extension
    sweep: str | None = None  # "module:function" (assembly) -> linear growth rate, or None
    nominal_design: bool = False  # its controller can be designed on other parameters
    montecarlo: MonteCarlo = MonteCarlo()  # its plant's draws and fall (testbench montecarlo)
    criteria_defaults: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    # kind -> key -> value for [[criteria]] keys its scenarios may leave out (the leg's
    # peak_torque signal); the general form has none, so there every such key is required


def load(target: str) -> Any:
    """The object at ``"module:attr"``, or the module itself for ``"module"``
    (ImportError/AttributeError as raised)."""
    module, _, attr = target.partition(":")
    obj = importlib.import_module(module)
    for part in attr.split(".") if attr else ():
        obj = getattr(obj, part)
    return obj


@functools.cache
def registered() -> dict[str, Rig]:
    """The rigs of the entry-point group, by name (each entry point loaded once)."""
    out: dict[str, Rig] = {}
    for name, target in entry_points(GROUP).items():
        rig = load(target)
        if isinstance(rig, Rig):
            out[name] = rig
    return dict(sorted(out.items()))


def find(name: str, source: str = "<scenario>", fld: str = "run.rig") -> Rig:
    """A registered rig by name, or the Rig at ``module:object``; InputError otherwise."""
    rigs = registered()
    if name in rigs:
        return rigs[name]
    expected = f"a registered rig {sorted(rigs)} or 'module:object'"
    if ":" not in name:
        raise InputError(Problem(source, fld, expected, repr(name)))
    try:
        rig = load(name)
    except (ImportError, AttributeError, ValueError) as e:
        raise InputError(Problem(source, fld, expected, f"{name!r} ({type(e).__name__}: "
                                 f"{e})")) from None
    if not isinstance(rig, Rig):
        raise InputError(Problem(source, fld, "a testbench.rig.Rig object",
                                 f"{name!r} is a {type(rig).__name__}"))
    return rig


def pick(raw: dict[str, Any], source: str, from_set: bool = False) -> Rig:
    """The rig a scenario names in ``[run] rig``, or the one registered rig claiming it."""
    run = raw.get("run") if isinstance(raw.get("run"), dict) else {}
    fld_file = "--set" if from_set else source
    if "rig" in run:
        if not isinstance(run["rig"], str):
            raise InputError(Problem(fld_file, "run.rig", "a rig name (a string)",
                                     repr(run["rig"])))
        return find(run["rig"], fld_file)
    rigs = registered()
    claiming = [r for r in rigs.values() if r.claims is not None and r.claims(raw)]
    if len(claiming) == 1:
        return claiming[0]
    found = ("claimed by " + ", ".join(r.name for r in claiming) if claiming else
             "none given, and no rig recognises its sections or plant")
    raise InputError(Problem(source, "run.rig", f"rig = one of {sorted(rigs)} or "
                             "'module:object' in [run] (or a [components] table: the general "
                             "form)", found))


def verbs() -> dict[str, tuple[str, str, str]]:
    """Every rig's CLI verbs: verb -> (module, adder, summary)."""
    out: dict[str, tuple[str, str, str]] = {}
    for rig in registered().values():
        out.update(rig.verbs)
    return out


def assemble(sc: Any, hil: str | None = None, design_params: dict[str, float] | None = None,
             check_only: bool = False):
    """The :class:`~testbench.assembly.Assembly` of a rig scenario, built by its rig
    (``design_params``: what the controller is told, e.g. a Monte Carlo's nominal leg;
    ``check_only``: validate's, passed to a rig's assemble that takes it)."""
    if check_only:
        import inspect

        build = load(sc.rig.assemble)
        if "check_only" in inspect.signature(build).parameters:
            return build(sc, hil, check_only=True)
        return build(sc, hil)
    if design_params is None:
        return load(sc.rig.assemble)(sc, hil)
    return load(sc.rig.assemble)(sc, hil, design_params)
