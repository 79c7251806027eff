"""One FMU without a scenario: ``testbench info MODEL.fmu`` and ``testbench run MODEL.fmu``.

``info`` reads the model description with ``fmpy.read_model_description`` (FMI 1, 2 and 3)
and prints what ``fmpy info`` prints — FMI version, kinds (CS/ME), platforms, every variable
with causality, variability, type, unit, start and description, the default experiment —
plus what the master does with each variable (``role``): ``bus input`` (driven by a
connection, else held at its start value), ``bus output`` (logged), ``parameter`` (settable
with ``--set NAME=VALUE`` or ``parameters``), ``start`` (a start value may be set),
``skipped`` (an input or output the master does not carry, e.g. a String) or ``internal``.
What the master would carry is asked of :class:`~testbench.fmu.FmuComponent` itself, so
the answer follows the adapter.

``run MODEL.fmu`` is the general form with one component (named after the model
identifier): :func:`single_fmu_doc` writes that scenario, ``--set NAME=VALUE`` sets a
parameter or start value, ``--stop-time``/``--step`` override the default experiment.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Any

from .errors import EXIT_BAD_INPUT, InputError, Problem
from .general_build import SETTABLE, _startable
from .general_ports import _base, unit_of


def _md(path: str) -> Any:
    p = Path(path)
    if not p.is_file():
        raise InputError(Problem(path, "", "an existing FMU file", "no such file"))
    from fmpy import read_model_description

    try:
        return read_model_description(str(p), validate=False)
    except Exception as e:  # fmpy raises plain exceptions for a zip that is not an FMU
        raise InputError(Problem(path, "", "an FMU (a zip with a modelDescription.xml)",
                                 f"{type(e).__name__}: {e}")) from None


def component_name(md: Any, path: str) -> str:
    """A component name for the FMU: its model identifier (else the file's stem)."""
    kind = md.coSimulation or md.modelExchange
    name = getattr(kind, "modelIdentifier", None) or Path(path).stem
    name = re.sub(r"[^\w-]", "_", name)
    return name if re.match(r"^[A-Za-z_]", name) else f"fmu_{name}"


def describe(path: str) -> dict[str, Any]:
    """Everything ``info --json`` prints (module docstring)."""
    from fmpy import supported_platforms

    md = _md(path)
    kinds = [k for k, v in (("CS", md.coSimulation), ("ME", md.modelExchange)) if v is not None]
    master: dict[str, Any] = {"runnable": True, "problem": None, "inputs": [], "outputs": []}
    try:
        from .fmu import FmuComponent

        comp = FmuComponent(component_name(md, path), path)
        master["inputs"], master["outputs"] = list(comp.inputs), list(comp.outputs)
        master["interface"] = comp.interface
    except InputError as e:
        master.update(runnable=False, problem="; ".join(f"{p.field + ': ' if p.field else ''}"
                                                         f"expected {p.expected}, got {p.found}"
                                                         for p in e.problems))
    on_in = {_base(n) for n in master["inputs"]}
    on_out = {_base(n) for n in master["outputs"]}
    variables = []
    for v in md.modelVariables:
        if v.name in on_in:
            role = "bus input"
        elif v.name in on_out:
            role = "bus output"
        elif v.causality in SETTABLE:
            role = "parameter"
        elif v.causality in ("input", "output"):
            role = "skipped"
        elif _startable(v):
            role = "start"
        else:
            role = "internal"
        dims = [d.start if d.start is not None else getattr(d.variable, "name", "?")
                for d in (getattr(v, "dimensions", None) or [])]
        variables.append({"name": v.name, "causality": v.causality,
                          "variability": v.variability, "type": v.type, "unit": unit_of(v),
                          "start": v.start, "initial": v.initial,
                          "description": v.description, "value_reference": v.valueReference,
                          "dimensions": dims, "role": role})
    de = md.defaultExperiment
    experiment = None if de is None else {
        k: (float(getattr(de, a)) if getattr(de, a) is not None else None)
        for k, a in (("start_time", "startTime"), ("stop_time", "stopTime"),
                     ("step_size", "stepSize"), ("tolerance", "tolerance"))}
    cs = md.coSimulation
    out = {"fmu": path, "fmi_version": md.fmiVersion, "model_name": md.modelName,
           "description": md.description, "guid": md.guid,
           "generation_tool": md.generationTool, "generation_date": md.generationDateAndTime,
           "kinds": kinds, "platforms": supported_platforms(path),
           "continuous_states": md.numberOfContinuousStates,
           "event_indicators": md.numberOfEventIndicators,
           "co_simulation": None if cs is None else {
               "model_identifier": cs.modelIdentifier,
               "can_handle_variable_communication_step_size":
                   bool(getattr(cs, "canHandleVariableCommunicationStepSize", False)),
               "fixed_internal_step_size": _opt_float(getattr(cs, "fixedInternalStepSize",
                                                              None))},
           "model_exchange": None if md.modelExchange is None else {
               "model_identifier": md.modelExchange.modelIdentifier},
           "default_experiment": experiment, "variables": variables, "master": master}
    return out


def _opt_float(v: Any) -> float | None:
    try:
        return None if v is None else float(v)
    except (TypeError, ValueError):
        return None


def _print(d: dict[str, Any]) -> None:
    w = sys.stdout.write
    w(f"{d['fmu']}\n")
    rows = [("FMI version", d["fmi_version"]), ("FMI types", ", ".join(d["kinds"])),
            ("Model name", d["model_name"]), ("Description", d["description"] or ""),
            ("Platforms", ", ".join(d["platforms"])),
            ("Continuous states", d["continuous_states"]),
            ("Event indicators", d["event_indicators"]),
            ("Generation tool", d["generation_tool"] or ""), ("GUID", d["guid"])]
    de = d["default_experiment"]
    if de:
        rows.append(("Default experiment", ", ".join(f"{k} {v:g}" for k, v in de.items()
                                                    if v is not None) or "(empty)"))
    else:
        rows.append(("Default experiment", "none"))
    cs = d["co_simulation"]
    if cs:
        rows.append(("Variable step", "yes" if cs["can_handle_variable_communication_step_size"]
                     else "no"))
        if cs["fixed_internal_step_size"]:
            rows.append(("Fixed internal step", f"{cs['fixed_internal_step_size']:g} s"))
    for k, v in rows:
        w(f"  {k + ':':<21}{v}\n")
    m = d["master"]
    how = ("as a co-simulation component" if m.get("interface") == "cs" else
           "as model exchange, integrated inside its component (RK4 sub-steps)")
    w("\nThe master: " + (f"runs it {how}" if m["runnable"]
                          else f"cannot run it ({m['problem']})") + "\n")
    w(f"  bus inputs:  {', '.join(m['inputs']) or 'none'}\n")
    w(f"  bus outputs: {', '.join(m['outputs']) or 'none'}\n")
    w("\nVariables:\n")
    head = ("name", "causality", "variability", "type", "unit", "start", "role", "description")
    table = [head] + [tuple("" if v[k] is None else str(v[k]) for k in head)
                      for v in d["variables"]]
    widths = [min(40, max(len(r[i]) for r in table)) for i in range(len(head) - 1)]
    for r in table:
        cells = [f"{r[i][:40]:<{widths[i]}}" for i in range(len(head) - 1)]
        w("  " + "  ".join(cells) + f"  {r[-1]}\n")


def cmd_info(args) -> int:
    from .cli_base import emit_json

    try:
        d = describe(args.fmu)
    except InputError as e:
        for line in str(e).splitlines():
            print(f"error: {line}", file=sys.stderr)
        if args.json:
            emit_json({"fmu": args.fmu, "outcome": "bad_input", "exit_code": EXIT_BAD_INPUT,
                       "message": str(e)})
        return EXIT_BAD_INPUT
    if args.json:
        emit_json({**d, "outcome": "passed", "exit_code": 0})
    else:
        _print(d)
    return 0


def single_fmu_doc(path: str, stop_time: float | None, step: float | None,
                   sets: list[str]) -> tuple[dict[str, Any], list[str]]:
    """The general-form scenario that runs the FMU alone, and the ``--set`` items rewritten
    for it (``NAME=VALUE`` -> ``COMPONENT.NAME=VALUE``; ``run.KEY=VALUE`` is kept)."""
    md = _md(path)
    name = component_name(md, path)
    names = {v.name for v in md.modelVariables}
    run: dict[str, Any] = {"name": Path(path).stem}
    de = md.defaultExperiment
    de_stop = _opt_float(getattr(de, "stopTime", None)) if de is not None else None
    if stop_time is not None:
        run["stop_time"] = stop_time
    if step is not None:
        run["step"] = step
    elif de is None or not _opt_float(getattr(de, "stepSize", None)):
        # no step stated: fmpy's default output interval, a 500th of the run
        stop = stop_time if stop_time is not None else de_stop
        if stop:
            run["step"] = _round_step(stop / 500)
    out_sets = []
    for item in sets:
        key = item.partition("=")[0].strip()
        if key in names or not key.startswith("run."):
            out_sets.append(f"{name}.{item.strip()}")
        else:
            out_sets.append(item)
    doc = {"run": run, "components": {name: {"fmu": str(Path(path).resolve())}}}
    return doc, out_sets


def _round_step(h: float) -> float:
    """``h`` rounded to whole microseconds (a run must be whole nanoseconds per step)."""
    return max(round(h * 1e6), 1) * 1e-6


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="describe an FMU: variables, kinds, default experiment, "
                       "and what the master does with it")
    p.add_argument("fmu", metavar="MODEL.fmu")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=cmd_info)
