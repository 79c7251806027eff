"""Scenario files: load a TOML scenario, apply ``--set`` overrides, validate every field.

A scenario is data (see ../shared/DESIGN.md): the run (its rig, plant URL, step, stop time,
algorithm), FMU parameter overrides, the controller and its parameters, a disturbance schedule
(:mod:`testbench.schedule`), pass/fail criteria (:mod:`testbench.criteria`), and the sections
of its rig (testbench/rig.py: e.g. the leg's ``[initial]`` and ``[sensors]``, parsed by the
rig, in ``Scenario.sections``). The loader knows no robot. Angles are in degrees where the key
ends in ``_deg``; everything else is SI. List entries are named with 0-based indices:
``disturbance[0].amplitude``.

Validation collects every problem in the file (and in the ``--set`` overrides, which are
applied to the raw TOML before validation so the same checks run) and raises one
:class:`~testbench.errors.InputError`. Problems caused by a ``--set`` carry the file
``"--set"``.
"""

from __future__ import annotations

import functools
import json
import math
import re
import tomllib
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from . import criteria as _criteria
from . import rig as _rig
from . import schedule as _schedule
from .errors import InputError, Problem
from .fields import Checker, Table, array_of_tables, show
from .sets import parse_value, set_items  # noqa: F401  (parse_value: re-exported)

REPO_ROOT = Path(__file__).resolve().parents[1]
# the sections every rig scenario has; a rig adds its own (Rig.sections)
SECTIONS = ("run", "plant", "controller", "disturbance", "criteria")
LIST_SECTIONS = ("disturbance", "criteria")
RUN_KEYS = ("name", "description", "plant", "step", "stop_time", "algorithm", "rig",
            "engine")
BUILD_HINT = "run `make` or `python -m plant_models.build`"
_CONTROLLER_TYPE = re.compile(r"^[A-Za-z_][\w-]*$|^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")
_SET_KEY = re.compile(r"^(?P<section>[A-Za-z_]\w*)(?:\[(?P<index>\d+)\])?\.(?P<key>[\w-]+)$")


# ------------------------------------------------------------------ configuration dataclasses
@dataclass(frozen=True)
class RunConfig:
    name: str
    description: str
    plant: str  # the URL as written: "fmu:PATH" or "serial:URL"
    plant_kind: Literal["fmu", "serial"]
    plant_target: str  # the FMU path as written, or the pyserial URL
    plant_path: Path | None  # the FMU file, resolved against the current dir then the repo
    step: float  # s
    stop_time: float  # s
    algorithm: Literal["gauss-seidel", "jacobi"]
    dt_ns: int
    n_steps: int
    rig: str = ""  # the rig's name (testbench/rig.py)
    extra: dict[str, Any] = field(default_factory=dict)  # the rig's [run] keys
    engine: Literal["native", "python"] = "native"  # testbench/native.py, or the Python path

    @property
    def stop_ns(self) -> int:
        return self.dt_ns * self.n_steps

    def __getattr__(self, name: str) -> Any:  # a rig's [run] key: sc.run.theta1o_deg
        extra = self.__dict__.get("extra") or {}
        if name in extra:
            return extra[name]
        raise AttributeError(f"{type(self).__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class ControllerConfig:
    type: str  # a registered name or "package.module:factory"
    rate_hz: float
    divider: int  # the controller runs every `divider` plant steps
    params: dict[str, Any] = field(default_factory=dict)  # validated by the factory


@dataclass(frozen=True)
class Scenario:
    path: str
    run: RunConfig
    plant_params: dict[str, float | int | bool]  # FMU parameter overrides
    controller: ControllerConfig
    disturbances: tuple[_schedule.Disturbance, ...]
    criteria: tuple[_criteria.Criterion, ...]  # one result each (recovery entries expanded)
    plant_inputs: tuple[str, ...]
    sets: tuple[str, ...]
    source: bytes  # the file exactly as read, for the MCAP attachment
    resolved: dict[str, Any]  # flat "section.key" -> value after defaults and --set
    warnings: tuple[str, ...] = ()  # accepted but worth saying (a pulse cut off by the stop)
    sections: dict[str, Any] = field(default_factory=dict)  # the rig's, as its parse gave
    rig_obj: "_rig.Rig | None" = field(default=None, repr=False, compare=False)

    def __getattr__(self, name: str) -> Any:  # a rig's section: sc.initial, sc.sensors
        sections = self.__dict__.get("sections") or {}
        if name in sections and name != "run":
            return sections[name]
        raise AttributeError(f"{type(self).__name__!r} has no attribute {name!r}")

    @property
    def rig(self) -> "_rig.Rig":
        return self.rig_obj

    def schedule(self) -> _schedule.Schedule:
        return _schedule.Schedule(self.disturbances, self.plant_inputs)

    def metadata(self) -> dict[str, str]:
        """``resolved`` as flat strings (MCAP metadata)."""
        return {k: v if isinstance(v, str) else json.dumps(v) for k, v in self.resolved.items()}


# ------------------------------------------------------------------ loading
def load_scenario(path: str | Path, sets: Sequence[str] = (),
                  plant_inputs: Sequence[str] | None = None, *,
                  require_plant: bool = True, general: bool = False) -> Scenario:
    """Read, override and validate a scenario; raise one InputError listing every problem.

    The scenario's rig (``[run] rig``, or the registered rig that claims it: testbench/rig.py)
    adds its sections and names the plant inputs a disturbance may drive (``plant_inputs``
    overrides them). ``require_plant=False`` accepts an ``fmu:`` plant whose file does not exist yet (its
    [plant] parameters are then not checked); an existing FMU is always checked.
    ``general=True``: a file in the general form (a ``[components]`` table) is loaded by
    :func:`testbench.general.load_general` and its GeneralScenario returned; otherwise it is
    bad input (the command needs a leg or biped scenario).
    """
    file = str(path)
    try:
        source = Path(path).read_bytes()
    except FileNotFoundError:
        raise InputError(Problem(file, "", "an existing scenario file", "no such file")) from None
    except OSError as e:
        reason = e.strerror or str(e)
        raise InputError(Problem(file, "", "a readable scenario file", reason)) from None
    try:
        raw = tomllib.loads(source.decode("utf-8"))
    except UnicodeDecodeError as e:
        reason = f"byte {e.start}: {e.reason}"
        raise InputError(Problem(file, "", "a UTF-8 text file", reason)) from None
    except tomllib.TOMLDecodeError as e:
        msg = str(e)
        m = re.search(r"\(at line (\d+), column (\d+)\)", msg)
        where = f"line {m[1]}, column {m[2]}" if m else ""
        found = msg[: m.start()].strip() if m else msg
        raise InputError(Problem(file, where, "valid TOML", found)) from None
    if "components" in raw:  # the general form (testbench/general.py)
        if not general:
            raise InputError(Problem(file, "components", "a leg or biped scenario for this "
                                     "command (a general-form file runs with `testbench run`)",
                                     "a general-form scenario"))
        from .general import load_general

        return load_general(raw, Path(path).parent, file, sets, source_bytes=source)
    run_sets = [x for x in sets if x.partition("=")[0].strip().startswith("run.")]
    peek = {**raw, "run": dict(raw["run"]) if isinstance(raw.get("run"), dict) else {}}
    _, run_set = apply_sets(peek, run_sets)  # [run] rig may come from a --set
    rig = _rig.pick(peek, file, "run.rig" in run_set)
    set_problems, from_set = apply_sets(raw, sets, SECTIONS + tuple(rig.sections))
    checker = Checker(file, from_set)
    checker.problems.extend(set_problems)
    inputs = rig.plant_inputs if plant_inputs is None else tuple(plant_inputs)
    scenario = _build(raw, checker, file, rig, tuple(inputs), tuple(sets), source,
                      require_plant)
    if checker.problems or scenario is None:
        raise InputError(checker.problems)
    return scenario


def apply_sets(raw: dict[str, Any], sets: Sequence[str], sections: Sequence[str] = SECTIONS
               ) -> tuple[list[Problem], frozenset[str]]:
    """Write ``KEY=VALUE`` overrides into the raw dict; return problems and the fields set.
    ``sections``: the sections a key may name."""
    problems: list[Problem] = []
    fields: set[str] = set()
    for it in set_items(sets, _SET_KEY, "run.stop_time or disturbance[0].amplitude", problems):
        key, section, index, name = it.key, it.section, it.index, it.name
        if section not in sections:
            problems.append(Problem("--set", key, "a key in one of the sections "
                                    + ", ".join(sections), repr(key)))
            continue
        if (section in LIST_SECTIONS) != (index is not None):
            form = f"{section}[N].KEY" if section in LIST_SECTIONS else f"{section}.KEY"
            problems.append(Problem("--set", key, f"a key written {form}", repr(key)))
            continue
        if index is not None:
            entries = raw.get(section)
            count = len(entries) if isinstance(entries, list) else 0
            if int(index) >= count:
                problems.append(Problem("--set", key, f"an index below {count} (the file has "
                                        f"{count} [[{section}]] entries)", index))
                continue
            target = entries[int(index)]
        else:
            target = raw.setdefault(section, {})
        if not isinstance(target, dict):
            problems.append(Problem("--set", key, f"[{section}] to be a table", show(target)))
            continue
        target[name] = parse_value(it.text)
        fields.add(key)
    return problems, frozenset(fields)


def _build(raw: dict[str, Any], c: Checker, file: str, rig: _rig.Rig,
           plant_inputs: tuple[str, ...], sets: tuple[str, ...], source: bytes,
           require_plant: bool) -> Scenario | None:
    sections = SECTIONS + tuple(rig.sections)
    for key in raw:
        if key not in sections:
            c.bad(key, "one of the sections " + ", ".join(f"[{s}]" for s in sections), repr(key))
    run, dt_ns, stop, fmu = _run(c.table(raw.get("run", {}), "run", RUN_KEYS + rig.run_keys),
                                 require_plant, rig.name)
    plant = _plant_params(c.table(raw.get("plant", {}), "plant", None), fmu)
    own = _rig.load(rig.parse)(raw, c) if rig.parse else {}
    controller = _controller(c.table(raw.get("controller", {}), "controller", None), dt_ns)
    items = array_of_tables(c, raw, "disturbance")
    disturbances = _schedule.parse_disturbances(items, c, plant_inputs, stop)
    complete = disturbances if len(disturbances) == len(items) else None
    crits = _criteria.parse_criteria(array_of_tables(c, raw, "criteria"), c, complete, stop,
                                     rig.criteria_defaults)
    if rig.check and own is not None:  # the rig's bounds (the leg's start rates, torques)
        _rig.load(rig.check)(c, plant, own, complete or (), stop)
    if c.problems or run is None or controller is None or own is None:
        return None
    own = dict(own)
    run = replace(run, extra=dict(own.pop("run", {})))
    scenario = Scenario(file, run, plant, controller, disturbances, crits, plant_inputs, sets,
                        source, {}, tuple(c.warnings), own, rig)
    scenario.resolved.update(_flatten(scenario))
    return scenario


def _run(t: Table, require_plant: bool, rig: str
         ) -> tuple[RunConfig | None, int | None, float | None, Path | None]:
    """The [run] table; and the step (ns), the stop time (s) and the FMU path, each when it
    alone is valid (so later sections are checked against them even if [run] has problems)."""
    c = t.checker
    name = t.string("name")
    description = t.string("description", "")
    url = t.string("plant")
    step = _schedule.time_number(t, "step", gt=0.0)
    stop = _schedule.time_number(t, "stop_time", gt=0.0)
    algorithm = t.string("algorithm", "gauss-seidel", ("gauss-seidel", "jacobi"))
    engine = t.string("engine", "native", ("native", "python"))
    dt_ns, n_steps = _schedule.step_count(c, step, stop)
    kind = target = path = None
    if url is not None:
        kind, sep, target = url.partition(":")
        if kind not in ("fmu", "serial") or not sep or not target:
            c.bad("run.plant", "'fmu:PATH' or 'serial:URL'", repr(url))
            kind = None
        elif kind == "fmu":
            path = _resolve_fmu(target)
            if not path.is_file() and require_plant:
                c.bad("run.plant", f"an existing FMU file ({BUILD_HINT} to build it)",
                      f"{target!r}, which is missing")
    good_stop = stop if n_steps is not None else None
    if None in (name, description, kind, algorithm, n_steps, engine):
        return None, dt_ns, good_stop, path
    return (RunConfig(name, description, url, kind, target, path, step, stop, algorithm,
                      dt_ns, n_steps, rig, engine=engine), dt_ns, good_stop, path)


def _resolve_fmu(target: str) -> Path:
    p = Path(target)
    if p.is_absolute() or p.exists():
        return p
    in_repo = REPO_ROOT / p
    return in_repo if in_repo.exists() else p


@functools.lru_cache(maxsize=8)
def _fmu_parameters(path: str, mtime_ns: int) -> dict[str, str]:
    """Parameter name -> FMI type ("Real", "Integer", "Boolean", ...) of an FMU."""
    from .fmu_archive import model_description

    md = model_description(path)
    return {v.name: v.type for v in md.modelVariables if v.causality == "parameter"}


def _plant_params(t: Table, fmu: Path | None) -> dict[str, float | int | bool]:
    """[plant] overrides, checked against the FMU's parameters when the FMU exists."""
    c = t.checker
    known: dict[str, str] | None = None
    if fmu is not None and fmu.is_file():
        try:
            known = _fmu_parameters(str(fmu), fmu.stat().st_mtime_ns)
        except Exception as e:  # fmpy raises plain Exception for a broken FMU
            c.bad("run.plant", "a readable FMU", f"{str(fmu)!r}: {e}")
    params: dict[str, Any] = {}
    for key, value in t.raw.items():
        fmi_type = known.get(key) if known is not None else "Real"
        if fmi_type is None:
            c.bad(t.field(key), f"a parameter of {fmu.name}: " + ", ".join(known),
                  repr(key))
        elif fmi_type == "Boolean":
            v = t.boolean(key)
            if v is not None:
                params[key] = v
        elif fmi_type == "Integer":
            v = t.integer(key)
            if v is not None:
                params[key] = v
        else:
            v = t.number(key)
            if v is not None:
                params[key] = v
    return params


def _controller(t: Table, dt_ns: int | None) -> ControllerConfig | None:
    c = t.checker
    kind = t.string("type")
    if kind is not None and not _CONTROLLER_TYPE.match(kind):
        c.bad("controller.type", "a registered name or 'package.module:factory'", repr(kind))
        kind = None
    step_rate = 1e9 / dt_ns if dt_ns else None
    rate = t.number("rate_hz", step_rate, gt=0.0)
    if rate is not None and rate < 1 / _schedule.MAX_TIME_S:
        c.bad("controller.rate_hz", f"a rate of at least {1 / _schedule.MAX_TIME_S:g} Hz (a "
              f"period of at most {_schedule.MAX_TIME_S:g} s)", repr(rate))
        rate = None
    divider = None
    if rate is not None and step_rate is not None:
        divider = round(step_rate / rate)
        if divider < 1 or abs(divider * rate - step_rate) > 1e-9 * step_rate:
            c.bad("controller.rate_hz", f"the step rate {step_rate:g} Hz divided by a "
                  "whole number", repr(rate))
            divider = None
    params: dict[str, Any] = {}
    for key, value in t.raw.items():
        if key in ("type", "rate_hz"):
            continue
        if _param_ok(value):
            params[key] = value
        else:
            c.bad(t.field(key), "a number, boolean, string or (nested) list of numbers",
                  show(value))
    if kind is None or divider is None:
        return None
    return ControllerConfig(kind, rate, divider, params)


def _param_ok(v: Any) -> bool:
    if isinstance(v, (bool, str)):
        return True
    if isinstance(v, (int, float)):
        return math.isfinite(v)
    if isinstance(v, list):
        return bool(v) and all(_param_ok(x) and not isinstance(x, (bool, str)) for x in v)
    return False


def _flatten(s: Scenario) -> dict[str, Any]:
    out: dict[str, Any] = {"scenario.path": s.path}
    run = asdict(s.run)
    run.update(run.pop("extra"))
    run["plant_path"] = str(s.run.plant_path) if s.run.plant_path else ""
    out.update({f"run.{k}": v for k, v in run.items()})
    out.update({f"plant.{k}": v for k, v in s.plant_params.items()})
    ctl = asdict(s.controller)
    out.update({f"controller.{k}": v for k, v in ctl.pop("params").items()})
    out.update({f"controller.{k}": v for k, v in ctl.items()})
    for name, value in s.sections.items():  # a rig's sections that are dataclasses
        if hasattr(value, "__dataclass_fields__"):
            out.update({f"{name}.{k}": v for k, v in asdict(value).items()})
    for i, d in enumerate(s.disturbances):
        keys = _schedule.COMMON_KEYS + _schedule.SHAPE_KEYS[d.shape]
        out.update({f"disturbance[{i}].{k}": v for k, v in asdict(d).items() if k in keys})
    for i, cr in enumerate(s.criteria):
        out[f"criteria[{i}].kind"] = cr.kind
        out.update({f"criteria[{i}].{k}": v for k, v in asdict(cr).items()})
    out["sets"] = list(s.sets)
    return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}
