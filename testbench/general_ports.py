"""What a component offers to the wiring: its variables, with causality, type, unit and
direct feedthrough, for the checks of the general form (:mod:`testbench.general_checks`).

An FMU's ports come from its model description (read with ``fmpy.read_model_description``,
FMI 2 and 3) and from the :class:`~testbench.fmu.FmuComponent` built on it: a variable is
*on the bus* when the component lists it (or its flattened elements ``y[0]``, ``y[1]``, …)
among its ``inputs``/``outputs``. A Python component (a controller) is described by its own
``inputs``/``outputs``, all Real, and two optional attributes:

- ``units``: ``{signal: unit}`` (a unit is compared with the other side of a connection);
- ``feedthrough``: ``True`` (default: every output depends on every input in the same step,
  as a controller that samples at t and answers at once does), ``False`` (no output depends
  on an input of the same step: a unit delay, an integrator that outputs its state), or
  ``{output: [inputs it depends on]}``.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

# FMI 2 and FMI 3 type names, by the kind a connection must agree on
KINDS = {"Real": "real", "Float64": "real", "Float32": "real",
         "Integer": "integer", "Int8": "integer", "UInt8": "integer", "Int16": "integer",
         "UInt16": "integer", "Int32": "integer", "UInt32": "integer", "Int64": "integer",
         "UInt64": "integer", "Enumeration": "enumeration", "Boolean": "boolean",
         "String": "string", "Binary": "binary", "Clock": "clock"}
_ELEMENT = re.compile(r"^(?P<base>.+?)\[(?P<i>[\d,\s]+)\]$")


@dataclass(frozen=True)
class Port:
    """One variable of one component."""

    name: str  # as on the bus (an element of an FMI 3 array is "y[0]")
    causality: str  # "input", "output", "parameter", "local", ...
    type: str  # the FMI type name ("Real", "Float64", "Boolean", ...); Python: "Real"
    unit: str | None = None
    description: str = ""
    start: Any = None
    initial: str | None = None
    variability: str | None = None
    on_bus: bool = False  # the master carries it (inputs/outputs of the component)

    @property
    def kind(self) -> str:
        return KINDS.get(self.type, self.type.lower())


@dataclass
class Ports:
    """The ports of one component and which outputs depend directly on which inputs."""

    component: str
    ports: dict[str, Port]  # every variable by name (an input of a Python component that
    # shares its name with an output is in ``input_ports`` only)
    bus_inputs: tuple[str, ...]
    bus_outputs: tuple[str, ...]
    # output -> inputs it depends on in the same step (None: on every input)
    feedthrough: dict[str, tuple[str, ...] | None] = field(default_factory=dict)
    fmu: bool = False
    input_ports: dict[str, Port] = field(default_factory=dict)

    def lookup(self, name: str, want: str) -> Port | None:
        """The port ``name``, preferring one of causality ``want`` ("input"/"output")."""
        if want == "input" and name in self.input_ports:
            return self.input_ports[name]
        return self.ports.get(name) or self.input_ports.get(name)

    def depends(self, output: str) -> tuple[str, ...]:
        """The bus inputs the bus output ``output`` depends on directly."""
        base = _base(output)
        deps = self.feedthrough.get(output, self.feedthrough.get(base, ()))
        if deps is None:
            return self.bus_inputs
        out: list[str] = []
        for d in deps:
            out += [i for i in self.bus_inputs if i == d or _base(i) == d]
        return tuple(dict.fromkeys(out))


def _base(name: str) -> str:
    m = _ELEMENT.match(name)
    return m["base"] if m else name


def unit_of(v: Any) -> str | None:
    """A model variable's unit: its own, else its declared type's (FMI 2 and 3)."""
    unit = getattr(v, "unit", None)
    if not unit:
        dt = getattr(v, "declaredType", None)
        unit = getattr(dt, "unit", None) if dt is not None else None
    return unit or None


def fmu_ports(name: str, md: Any, inputs: Iterable[str], outputs: Iterable[str]) -> Ports:
    """The ports of an FMU component from its model description and bus signals."""
    inputs, outputs = tuple(inputs), tuple(outputs)
    on_bus = {_base(n) for n in inputs + outputs}
    ports: dict[str, Port] = {}
    for v in md.modelVariables:
        ports[v.name] = Port(v.name, v.causality or "local", v.type, unit_of(v),
                             v.description or "", v.start, v.initial, v.variability,
                             v.name in on_bus)
    for n in inputs + outputs:  # array elements as their own ports
        b = _base(n)
        if n not in ports and b in ports:
            p = ports[b]
            ports[n] = Port(n, p.causality, p.type, p.unit, p.description, None, p.initial,
                            p.variability, True)
    feed: dict[str, tuple[str, ...] | None] = {}
    for unknown in getattr(md, "outputs", []) or []:
        deps = getattr(unknown, "dependencies", None)
        var = unknown.variable.name
        # FMI: no dependencies attribute = depends on every known (fmpy gives None or [])
        feed[var] = None if deps is None else tuple(d.name for d in deps)
    for o in outputs:
        feed.setdefault(_base(o), None)
    return Ports(name, ports, inputs, outputs, feed, fmu=True)


def python_ports(comp: Any) -> Ports:
    """The ports of a Python component (module docstring: ``units``, ``feedthrough``)."""
    units = dict(getattr(comp, "units", None) or {})
    ins = {n: Port(n, "input", "Real", units.get(n), on_bus=True) for n in comp.inputs}
    ports = {n: Port(n, "output", "Real", units.get(n), on_bus=True) for n in comp.outputs}
    ft = getattr(comp, "feedthrough", True)
    if ft is True:
        feed: dict[str, tuple[str, ...] | None] = {o: None for o in comp.outputs}
    elif ft is False:
        feed = {o: () for o in comp.outputs}
    else:
        feed = {o: tuple(ft.get(o, ())) for o in comp.outputs}
    return Ports(comp.name, ports, tuple(comp.inputs), tuple(comp.outputs), feed,
                 input_ports=ins)
