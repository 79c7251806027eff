"""Building the components of a general-form scenario from their ``[components.NAME]`` tables.

``fmu = PATH`` builds a :class:`~testbench.fmu.FmuComponent` (the path is relative to the
scenario's folder); ``parameters`` and ``start`` are checked against the model description
(a parameter must be one, a start value needs an input or ``initial = exact/approx``; the
value's type must fit the variable's) and set before initialisation. ``controller = NAME |
package.module:factory`` calls the factory from :mod:`controllers.registry` with a
:class:`~controllers.registry.ControllerContext` (``dt_s``: the component's own step) and its
``parameters``; its ``start`` table holds values for its inputs that nothing drives.
``divider = M`` (steps every M run steps) or ``step = S`` (a whole multiple of ``run.step``).

Problems go to the :class:`~testbench.fields.Checker`; nothing is started or extracted.
"""

from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path
from typing import Any

from .errors import InputError
from .fields import Checker, Table, show
from .general_ports import KINDS, Ports, fmu_ports, python_ports

COMPONENT_KEYS = ("fmu", "controller", "parameters", "start", "divider", "step", "interface",
                  "max_step")
_NAME = re.compile(r"^[A-Za-z_][\w-]*$")
_CONTROLLER = re.compile(r"^[A-Za-z_][\w-]*$|^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")
_ELEMENT = re.compile(r"^(?P<base>.+?)\[(?P<i>\d+)\]$")
SETTABLE = ("parameter", "structuralParameter")


class Built:
    """One component table, as far as it could be built."""

    def __init__(self, name: str, t: Table):
        self.name, self.t = name, t
        self.md: Any = None  # the FMU's model description
        self.component: Any = None
        self.ports: Ports | None = None
        self.kind = "fmu" if "fmu" in t.raw else "controller"
        self.target: str | None = None
        self.path: Path | None = None
        self.parameters: dict[str, Any] = {}
        self.start: dict[str, Any] = {}
        self.interface: str | None = None  # "cs" | "me"; None: the adapter's default
        self.max_step: float | None = None
        self._divider: int | None = 1

    def field(self, key: str) -> str:
        return f"components.{self.name}.{key}"

    def divider(self, dt_ns: int | None, c: Checker) -> int | None:
        """The rate divider from ``divider`` or ``step`` (reported once, when bad)."""
        t = self.t
        if "divider" in t.raw and "step" in t.raw:
            c.bad(self.field("step"), "either divider or step, not both", "both")
            return None
        if "step" in t.raw:
            h = t.number("step", gt=0.0)
            if h is None or dt_ns is None:
                return None
            m = round(h * 1e9 / dt_ns)
            if m < 1 or abs(m * dt_ns - h * 1e9) > 1e-3:
                c.bad(self.field("step"), f"a whole multiple of run.step ({dt_ns * 1e-9:g} s)",
                      repr(h))
                return None
            return m
        return t.integer("divider", 1, ge=1)

    def start_value(self, signal: str) -> float:
        """The value an undriven input holds: the ``start`` table's, else the FMU's."""
        if signal in self.start:
            return float(self.start[signal])
        if self.ports is None:
            return 0.0
        m = _ELEMENT.match(signal)
        base, i = (m["base"], int(m["i"])) if m and signal not in self.ports.ports else (signal, 0)
        if base in self.start and isinstance(self.start[base], list):
            return float(self.start[base][i])
        port = self.ports.lookup(base, "input")
        return _number(port.start if port is not None else None, i)

    def describe(self) -> dict[str, Any]:
        d: dict[str, Any] = {self.kind: self.target}
        if self.path is not None:
            d["path"] = str(self.path)
        d["parameters"] = dict(self.parameters)
        d["start"] = dict(self.start)
        if self.component is not None and getattr(self.component, "interface", None):
            d["interface"] = self.component.interface
        if self.max_step is not None:
            d["max_step"] = self.max_step
        return d

    def close(self) -> None:
        if self.component is not None:
            try:
                self.component.close()
            except Exception:  # a component that was never started may still complain
                pass


def _number(text: Any, i: int = 0) -> float:
    """An FMI start attribute as a float (the i-th of an array's; Booleans as 0/1)."""
    if text is None:
        return 0.0
    parts = str(text).split()
    if not parts:
        return 0.0
    word = parts[min(i, len(parts) - 1)]
    if word in ("true", "false"):
        return 1.0 if word == "true" else 0.0
    try:
        return float(word)
    except ValueError:
        return 0.0


def parse_components(raw: dict[str, Any], base_dir: Path, c: Checker,
                     short: dict[str, dict[str, Any]]) -> dict[str, Built]:
    """Every component table; FMUs are built here (controllers by :func:`build_controllers`,
    once the step is known)."""
    built: dict[str, Built] = {}
    for name, table in raw.items():
        if not _NAME.match(name):
            c.bad(f"components.{name}", "a component name of letters, digits, _ and - "
                  "(no dots)", repr(name))
            continue
        t = c.table(table, f"components.{name}", COMPONENT_KEYS)
        b = Built(name, t)
        built[name] = b
        if not isinstance(table, dict):
            continue
        if ("fmu" in table) == ("controller" in table):
            c.bad(f"components.{name}", "exactly one of fmu = PATH or controller = NAME",
                  "both" if "fmu" in table else "neither")
            continue
        for sub in ("parameters", "start"):
            if not isinstance(table.get(sub, {}), dict):
                c.bad(b.field(sub), "a table", show(table[sub]))
        if b.kind == "fmu":
            _build_fmu(b, base_dir, c, short.get(name, {}))
        else:
            b.target = t.string("controller")
    return built


def _build_fmu(b: Built, base_dir: Path, c: Checker, short: dict[str, Any]) -> None:
    from fmpy import read_model_description

    from .fmu import FmuComponent

    target = b.t.string("fmu")
    if target is None:
        return
    b.target = target
    path = Path(target) if Path(target).is_absolute() else base_dir / target
    b.path = path
    if not path.is_file():
        c.bad(b.field("fmu"), "an existing FMU file (relative to the scenario's folder)",
              f"{target!r} ({path}), which is missing")
        return
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as e:  # fmpy raises plain exceptions for a zip that is not an FMU
        c.bad(b.field("fmu"), "an FMU (a zip with a modelDescription.xml)",
              f"{target!r}: {type(e).__name__}: {e}")
        return
    b.md = md  # its default experiment counts even when the adapter refuses the FMU
    variables = {v.name: v for v in md.modelVariables}
    raw_p = b.t.raw.get("parameters", {}) if isinstance(b.t.raw.get("parameters"), dict) else {}
    raw_s = b.t.raw.get("start", {}) if isinstance(b.t.raw.get("start"), dict) else {}
    for name, value in short.items():  # --set COMPONENT.NAME: a parameter or a start value
        v = variables.get(name)
        sub = "parameters" if v is not None and v.causality in SETTABLE else "start"
        (raw_p if sub == "parameters" else raw_s)[name] = value
        c.from_set = c.from_set | {f"components.{b.name}.{sub}.{name}"}
    settable = FmuComponent.settable_types  # what the adapter sets before initialisation
    params = sorted(n for n, v in variables.items() if v.causality in SETTABLE)
    startable = sorted(n for n, v in variables.items() if _startable(v))
    for sub, raw, ok, names in (("parameters", raw_p, lambda v: v.causality in SETTABLE, params),
                                ("start", raw_s, _startable, startable)):
        for key, value in raw.items():
            f = b.field(f"{sub}.{key}")
            v = variables.get(key)
            if v is None or not ok(v):
                what = "a parameter" if sub == "parameters" else \
                    "a variable with a start value (an input, or initial = exact or approx)"
                found = repr(key) if v is None else f"{key!r}, a {v.causality} " \
                    f"{v.variability or ''} variable".replace("  ", " ")
                c.bad(f, f"{what} of {b.name}: {', '.join(names) or 'none'}", found)
                continue
            if v.type not in settable:
                c.bad(f, f"a variable of type {', '.join(settable)} (the FMU adapter sets "
                      "only those before initialisation)", f"{key!r}, a {v.type}")
                continue
            if _fits(v.type, value):
                (b.parameters if sub == "parameters" else b.start)[key] = value
            else:
                c.bad(f, f"a {v.type} value for {key}", show(value))
    # co-simulation (the default when the FMU has it) or model exchange, integrated inside
    # the component with RK4 sub-steps of at most max_step (README, "FMUs the master runs")
    interface = b.t.string("interface", None, ("cs", "me"))
    max_step = b.t.number("max_step", None, gt=0.0)
    b.interface, b.max_step = interface, max_step
    try:  # the adapter sets both before initialisation
        comp = FmuComponent(b.name, path, parameters=b.parameters, start=b.start,
                            interface=interface, max_step=max_step)
    except InputError as e:
        for p in e.problems:  # a value's problem on its own field; the file's on "fmu"
            sub, _, key = p.field.partition(".")
            if sub == b.name and key:
                key = key if key.startswith("start.") else f"parameters.{key}"
                c.bad(b.field(key), p.expected, p.found)
                continue
            what = f" ({p.field})" if p.field else ""
            c.bad(b.field("fmu"), p.expected + what, f"{target!r}: {p.found}")
        return
    b.component = comp
    b.ports = fmu_ports(b.name, md, comp.inputs, comp.outputs)


def _startable(v: Any) -> bool:
    if v.causality in SETTABLE or v.causality == "independent" or v.variability == "constant":
        return False
    return v.causality == "input" or v.initial in ("exact", "approx")


def _fits(fmi_type: str, value: Any) -> bool:
    kind = KINDS.get(fmi_type, "")
    if kind == "real":
        return isinstance(value, (int, float)) and not isinstance(value, bool) \
            and math.isfinite(value)
    if kind in ("integer", "enumeration"):
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == "boolean":
        return isinstance(value, bool)
    if kind == "string":
        return isinstance(value, str)
    return False


def build_controllers(built: dict[str, Built], dividers: dict[str, int | None],
                      dt_ns: int | None, source: str, c: Checker,
                      short: dict[str, dict[str, Any]]) -> None:
    """Call each controller's factory with its parameters (its step needs ``dt_ns``)."""
    from .component import Component
    from .registry import ControllerContext, resolve
    from .scenario import _param_ok

    for name, b in built.items():
        if b.kind != "controller" or b.target is None:
            continue
        if not _CONTROLLER.match(b.target):
            c.bad(b.field("controller"), "a registered name or 'package.module:factory'",
                  repr(b.target))
            continue
        raw_p = dict(b.t.raw.get("parameters", {}) or {}) \
            if isinstance(b.t.raw.get("parameters"), dict) else {}
        for key, value in short.get(name, {}).items():
            raw_p[key] = value
            c.from_set = c.from_set | {b.field(f"parameters.{key}")}
        bad = False
        for key, value in raw_p.items():
            if not _param_ok(value):
                c.bad(b.field(f"parameters.{key}"), "a number, boolean, string or (nested) "
                      "list of numbers", show(value))
                bad = True
        m = dividers.get(name)
        if bad or m is None or dt_ns is None:
            continue
        b.parameters = raw_p
        ctx = ControllerContext(name, dt_ns * m * 1e-9, {}, source)
        try:
            comp = resolve(b.target, source)(ctx, dict(raw_p))
        except InputError as e:
            for p in e.problems:
                fld = p.field
                if fld.startswith("controller."):
                    key = fld.partition(".")[2]
                    fld = b.field("controller" if key == "type" else f"parameters.{key}")
                c.problems.append(replace(p, field=fld,
                                          file="--set" if fld in c.from_set else p.file))
            continue
        except Exception as e:  # a user's factory failing is still a scenario problem
            c.bad(b.field("controller"), f"a controller built by {b.target}",
                  f"{type(e).__name__}: {e}")
            continue
        if not isinstance(comp, Component):
            c.bad(b.field("controller"), "a factory returning a Component (name, inputs, "
                  "outputs, start, step, safe_stop, close)", type(comp).__name__)
            continue
        if comp.name != name:
            c.bad(b.field("controller"), f"a component named {name!r} (the factory's "
                  "ControllerContext.name)", repr(comp.name))
            continue
        b.component = comp
        b.ports = python_ports(comp)
        raw_s = b.t.raw.get("start", {}) if isinstance(b.t.raw.get("start"), dict) else {}
        for key, value in raw_s.items():
            if key not in comp.inputs:
                c.bad(b.field(f"start.{key}"), f"an input of {name}: "
                      f"{', '.join(comp.inputs) or 'none'}", repr(key))
            elif not _fits("Real", value):
                c.bad(b.field(f"start.{key}"), "a number", show(value))
            else:
                b.start[key] = float(value)
