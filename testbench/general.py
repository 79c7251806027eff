"""The general form of a scenario: a system of any FMUs and controllers, from a file.

Contract: docs/CLI.md, "Systems of any FMUs". A scenario is in the general form when it has
a ``[components]`` table (:func:`testbench.scenario.load_scenario` dispatches here)::

    [run]                      # step (s), stop_time (s), algorithm, name, description
    [components.NAME]          # fmu = PATH (relative to the file) | controller = NAME|mod:factory
                               # parameters = {...}, start = {...}, divider = M | step = S
    [[connections]]            # from = "A.y", to = "B.u", allow_unit_mismatch = false
    [[disturbance]]            # input = "B.v": any input no connection drives
    [[criteria]]               # signals are COMPONENT.VARIABLE

Components step in file order (Gauss-Seidel). ``step``/``stop_time`` default to the default
experiment of the system's FMU when it has exactly one. An input nobody drives holds its start
value (the ``start`` table's, else the FMU's) unless disturbances drive it: then it is their
sum. Criteria measure deviations from 0 (in radians where a key ends in ``_deg``).
``--set`` keys: ``run.KEY``, ``disturbance[N].KEY``, ``criteria[N].KEY``,
``connections[N].KEY``, ``COMPONENT.NAME`` (an FMU parameter, or a start value; a
controller parameter), ``COMPONENT.parameters.NAME``, ``COMPONENT.start.NAME``.

Use: ``load_general(doc, base_dir, source)`` on the parsed TOML dict returns a
:class:`GeneralScenario`; its ``assembly`` is what ``runner.run`` needs. Loading builds the
components (a controller factory runs; an FMU's model description is read, nothing is
extracted), so every wiring problem is found before a run, all at once.
"""

from __future__ import annotations

import copy
import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


from . import criteria as _criteria
from . import schedule as _schedule
from .algorithm import Algorithm
from .assembly import Assembly
from .errors import InputError, Problem
from .fields import Checker, Table, array_of_tables, show
from .sets import parse_value, set_items
from .general_build import build_controllers, parse_components
from .general_checks import Wire, check_connections, check_cycles, check_steps
from .observer import RunInfo
from .system import System

SECTIONS = ("run", "components", "connections", "disturbance", "criteria")
RUN_KEYS = ("name", "description", "step", "stop_time", "algorithm", "engine")
_SET_KEY = re.compile(r"^(?P<section>[A-Za-z_][\w-]*)(?:\[(?P<index>\d+)\])?\.(?P<key>.+)$")


@dataclass(frozen=True)
class GeneralRun:
    name: str
    description: str
    step: float  # s
    stop_time: float  # s
    algorithm: str
    dt_ns: int
    n_steps: int
    engine: str = "native"  # testbench/native.py, or "python"

    @property
    def stop_ns(self) -> int:
        return self.dt_ns * self.n_steps


GeneralAssembly = Assembly  # the one Assembly type (testbench/assembly.py)


@dataclass
class GeneralScenario:
    path: str
    run: GeneralRun
    components: dict[str, dict[str, Any]]  # name -> its expanded description
    wires: tuple[Wire, ...]
    externals: dict[str, float]  # undriven input -> start value
    disturbances: tuple[_schedule.Disturbance, ...]
    criteria: tuple[_criteria.Criterion, ...]
    sets: tuple[str, ...]
    source: bytes
    assembly: GeneralAssembly | None = field(default=None, repr=False)
    general: bool = True
    warnings: tuple[str, ...] = ()  # accepted but worth saying (a pulse cut off by the stop)

    def expanded(self) -> dict[str, Any]:
        """The system in the general form (``validate --expand``)."""
        from .general_expand import expand

        return expand(self.assembly.system, self.assembly.algorithm, self.components,
                      self.externals, self.disturbances)


# ------------------------------------------------------------------ --set
def apply_general_sets(doc: dict[str, Any], sets: Sequence[str]
                       ) -> tuple[list[Problem], set[str], dict[str, dict[str, Any]]]:
    """Write ``--set`` overrides into ``doc``. Returns problems, the fields set, and the
    ``COMPONENT.NAME`` shorthands (component -> name -> value), which the builder routes to
    ``parameters`` or ``start`` once it knows the FMU's variables."""
    problems: list[Problem] = []
    fields: set[str] = set()
    short: dict[str, dict[str, Any]] = {}
    comps = doc.get("components") if isinstance(doc.get("components"), dict) else {}
    for it in set_items(sets, _SET_KEY, "run.stop_time or COMPONENT.PARAMETER", problems):
        key, section, index, name = it.key, it.section, it.index, it.name
        value = parse_value(it.text)
        if section in ("disturbance", "criteria", "connections"):
            entries = doc.get(section)
            count = len(entries) if isinstance(entries, list) else 0
            if index is None or int(index) >= count or not isinstance(entries[int(index)], dict):
                problems.append(Problem("--set", key, f"{section}[N].KEY with N below {count} "
                                        f"(the file has {count} [[{section}]] entries)", repr(key)))
                continue
            entries[int(index)][name] = value
            fields.add(key)
        elif section == "run" and index is None:
            if not isinstance(doc.setdefault("run", {}), dict):
                problems.append(Problem("--set", key, "[run] to be a table", "something else"))
                continue
            doc["run"][name] = value
            fields.add(key)
        elif section in comps and index is None and isinstance(comps[section], dict):
            table, _, var = name.partition(".")
            if table in ("parameters", "start") and var:
                comps[section].setdefault(table, {})
                if isinstance(comps[section][table], dict):
                    comps[section][table][var] = value
                fields.add(f"components.{section}.{name}")
            else:
                short.setdefault(section, {})[name] = value
        else:
            problems.append(Problem("--set", key, "a key run.KEY, disturbance[N].KEY, "
                                    "criteria[N].KEY, connections[N].KEY or COMPONENT.NAME with "
                                    f"COMPONENT one of {', '.join(comps) or 'none'}", repr(key)))
    return problems, fields, short


# ------------------------------------------------------------------ loading
def load_general(doc: dict[str, Any], base_dir: str | Path, source: str,
                 sets: Sequence[str] = (), *, source_bytes: bytes = b"") -> GeneralScenario:
    """Validate a parsed general-form scenario and build its system; one InputError lists
    every problem. ``base_dir`` is where relative FMU paths start (the file's folder)."""
    doc = copy.deepcopy(doc)
    set_problems, from_set, short = apply_general_sets(doc, sets)
    c = Checker(source, frozenset(from_set))
    c.problems.extend(set_problems)
    for key in doc:
        if key not in SECTIONS:
            c.bad(key, "one of the sections " + ", ".join(f"[{s}]" for s in SECTIONS), repr(key))
    run_t = c.table(doc.get("run", {}), "run", RUN_KEYS)
    comps_raw = doc.get("components")
    if not isinstance(comps_raw, dict) or not comps_raw:
        c.bad("components", "a table of components [components.NAME]", show(comps_raw))
        comps_raw = {}
    built = parse_components(comps_raw, Path(base_dir), c, short)
    fmu_mds = {n: b.md for n, b in built.items() if b.md is not None}
    fmus = [b for b in built.values() if b.kind == "fmu"]
    lone = fmus[0].md if len(fmus) == 1 else None
    run = _run(run_t, lone, Path(source).stem)
    dt_ns = run.dt_ns if isinstance(run, GeneralRun) else run[0]
    n_steps = run.n_steps if isinstance(run, GeneralRun) else run[1]
    dividers = {name: b.divider(dt_ns, c) for name, b in built.items()}
    build_controllers(built, dividers, dt_ns, source, c, short)
    ports = {n: b.ports for n, b in built.items() if b.ports is not None}
    items = doc.get("connections", [])
    if not isinstance(items, list):
        c.bad("connections", "an array of tables [[connections]]", show(items))
        items = []
    wires = check_connections(items, ports, c, unbuilt=set(built) - set(ports))
    driven = {w.target for w in wires}
    externals: dict[str, float] = {}
    for name, p in ports.items():
        for i in p.bus_inputs:
            full = f"{name}.{i}"
            if full not in driven:
                externals[full] = built[name].start_value(i)
    stop = run.stop_time if isinstance(run, GeneralRun) else None
    d_items = array_of_tables(c, doc, "disturbance")
    disturbances = _schedule.parse_disturbances(d_items, c, tuple(externals), stop)
    complete = disturbances if len(disturbances) == len(d_items) else None
    crits = _criteria.parse_criteria(array_of_tables(c, doc, "criteria"), c, complete, stop)
    check_steps(ports, fmu_mds, dt_ns, n_steps, {n: d or 1 for n, d in dividers.items()}, c)
    if isinstance(run, GeneralRun) and run.algorithm == "gauss-seidel" and ports:
        check_cycles(list(ports), ports, wires, c)
    system = None
    if not c.problems and isinstance(run, GeneralRun):
        comps = [b.component for b in built.values()]
        system = System(comps, [f"{w.source} -> {w.target}" for w in wires], list(externals),
                        source=source)
        equilibrium = {s: 0.0 for s in system.signal_names}
        c.problems.extend(_criteria.check_signals(crits, system.signal_names, equilibrium,
                                                  source))
    if c.problems:
        for b in built.values():
            b.close()
        raise InputError(c.problems)
    sc = GeneralScenario(source, run, {n: b.describe() for n, b in built.items()},
                         tuple(wires), externals, disturbances, crits, tuple(sets),
                         source_bytes, warnings=tuple(c.warnings))
    algorithm = Algorithm(system, run.dt_ns, run.algorithm, dividers,
                          getattr(run, "engine", "native"))
    schedule = _schedule.Schedule(disturbances, tuple(externals), externals)
    table = schedule.stream(run.dt_ns, run.n_steps)  # memory does not grow with the run
    edges = schedule.events(run.dt_ns, run.n_steps)
    info = RunInfo(source, run.dt_ns, run.stop_ns, _metadata(sc, built),
                   ((Path(source).name, source_bytes),) if source_bytes else ())
    sc.assembly = GeneralAssembly(sc, system, algorithm, table, edges, info, equilibrium)
    return sc


def _run(t: Table, lone_md: Any, default_name: str
         ) -> GeneralRun | tuple[int | None, int | None]:
    """The [run] table; a GeneralRun, or (dt_ns, n_steps) as far as they are valid."""
    c = t.checker
    de = getattr(lone_md, "defaultExperiment", None) if lone_md is not None else None
    de_step = _float(getattr(de, "stepSize", None)) if de is not None else None
    de_stop = _float(getattr(de, "stopTime", None)) if de is not None else None
    hint = " (or a default experiment in the system's one FMU)"
    step = _schedule.time_number(t, "step", de_step, gt=0.0) if "step" in t.raw or de_step \
        else _required(t, "step", hint)
    stop = _schedule.time_number(t, "stop_time", de_stop, gt=0.0) \
        if "stop_time" in t.raw or de_stop \
        else _required(t, "stop_time", hint)
    name = t.string("name", default_name)
    description = t.string("description", "")
    algorithm = t.string("algorithm", "gauss-seidel", ("gauss-seidel", "jacobi"))
    engine = t.string("engine", "native", ("native", "python"))
    dt_ns, n_steps = _schedule.step_count(c, step, stop)
    if None in (name, description, algorithm, dt_ns, n_steps, engine):
        return dt_ns, n_steps
    return GeneralRun(name, description, step, stop, algorithm, dt_ns, n_steps, engine)


def _required(t: Table, key: str, hint: str) -> None:
    t.checker.bad(t.field(key), "a number > 0" + hint, "nothing (the key is required)")
    return None


def _float(v: Any) -> float | None:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) and x > 0 else None


def _metadata(sc: GeneralScenario, built: dict) -> dict[str, str]:
    from .provenance import provenance

    md = {"scenario": sc.path, "scenario.name": sc.run.name, "form": "general",
          "step_ns": str(sc.run.dt_ns), "stop_ns": str(sc.run.stop_ns),
          "algorithm": sc.run.algorithm, "sets": " ".join(sc.sets),
          "components": json.dumps(sc.components, sort_keys=True, default=str),
          "connections": json.dumps([{"from": w.source, "to": w.target} for w in sc.wires]),
          **provenance()}
    for name, b in built.items():
        if b.md is not None:
            md[f"{name}.fmu_guid"] = str(b.md.guid)
    return md
