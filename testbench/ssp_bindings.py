"""The shared half of the SSP reader (:mod:`testbench.ssp`): reporting problems against the
SSD's lines, walking children with the unsupported ones reported, and the parameter bindings
(``ssd:ParameterBinding`` from ``.ssv`` files or inline, with ``prefix``) turned into each
component's ``parameters`` and ``start`` tables.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import Problem
from .ssp_package import Package, resolve
from .ssp_values import Value, read_parameter_set, to_fmu_value
from .ssp_xml import Document, XmlError, parse, qname, split

PSET_TYPE = "application/x-ssp-parameter-set"
SETTABLE_INITIAL = ("exact", "approx")


@dataclass
class Comp:
    """One FMU component as read: its connectors and the values bound to its variables."""

    name: str
    fmu: Path
    md: Any  # fmpy ModelDescription
    connectors: dict[str, tuple[str, ET.Element]]  # name -> (kind, element)
    values: dict[str, Value] = field(default_factory=dict)
    step: float | None = None  # its own communication step (osp:StepSizeHint)


class ReaderBase:
    """Problems, warnings and the parameter bindings of one SSD being read."""

    def __init__(self, pkg: Package):
        self.pkg = pkg
        self.file = pkg.label(pkg.ssd)
        self.problems: list[Problem] = []
        self.warnings: list[str] = []
        self.doc: Document | None = None

    # ---------------------------------------------------------------- helpers
    def bad(self, el: ET.Element, expected: str, found: str, detail: str = "",
            file: str | None = None, doc: Document | None = None) -> None:
        self.problems.append(Problem(file or self.file, (doc or self.doc).where(el, detail),
                                     expected, found))

    def unsupported(self, el: ET.Element, why: str, detail: str = "") -> None:
        self.bad(el, why, f"an unsupported {qname(el.tag)}", detail)

    def children(self, el: ET.Element, known: dict[str, str | None],
                 ignored: tuple[str, ...] = ()) -> dict[str, list[ET.Element]]:
        """Children of ``el`` by ``prefix:local``; SSP elements neither known nor ignored are
        reported unsupported (``known`` maps a refused one to the reason)."""
        out: dict[str, list[ET.Element]] = {}
        for c in el:
            prefix, local = split(c.tag)
            if prefix is None:  # a foreign namespace: annotation content, not ours
                continue
            key = f"{prefix}:{local}" if prefix else local
            if key in ignored:
                continue
            if key in known and known[key] is None:
                out.setdefault(key, []).append(c)
            elif key in known:
                self.unsupported(c, known[key])
            else:
                self.bad(c, f"one of {', '.join(k for k in known if known[k] is None)} inside "
                         f"{qname(el.tag)}", f"an unsupported {qname(c.tag)}")
        return out
    # ---------------------------------------------------------------- parameters
    def bindings(self, pbs: ET.Element, comp: Comp | None) -> list[Value]:
        """Every value of every ssd:ParameterBinding under ``pbs``, in document order, with
        each binding's prefix applied."""
        out: list[Value] = []
        for pb in self.children(pbs, {"ssd:ParameterBinding": None}).get(
                "ssd:ParameterBinding", []):
            typ = pb.get("type", PSET_TYPE)
            if typ != PSET_TYPE:
                self.bad(pb, f"type {PSET_TYPE}", repr(typ), "type")
                continue
            kids = self.children(pb, {"ssd:ParameterValues": None, "ssd:ParameterMapping":
                                      "a binding without parameter mapping (name the "
                                      "variables in the parameter set itself)"},
                                 ("ssd:Annotations",))
            src = pb.get("source")
            values: list[Value] = []
            if src is not None:
                if pb.get("sourceBase", "SSD") != "SSD":
                    self.bad(pb, "sourceBase SSD (a parameter file in the package)",
                             repr(pb.get("sourceBase")), "sourceBase")
                    continue
                path, why = resolve(self.pkg, src, self.pkg.ssd.parent)
                if path is None:
                    self.bad(pb, "a source naming an .ssv file in the package", why, "source")
                    continue
                label = self.pkg.label(path)
                try:
                    doc = parse(path.read_bytes())
                except XmlError as e:
                    self.problems.append(Problem(label, f"line {e.line}" if e.line else "",
                                                 "a well-formed SSV (XML)", str(e)))
                    continue
                values = read_parameter_set(doc, doc.root, label, self.problems)
            else:
                for pv in kids.get("ssd:ParameterValues", []):
                    sets = [c for c in pv if split(c.tag)[0] is not None]
                    if len(sets) != 1:
                        self.bad(pv, "one ssv:ParameterSet", f"{len(sets)} elements")
                        continue
                    values += read_parameter_set(self.doc, sets[0], self.file, self.problems)
            prefix = pb.get("prefix", "")
            out += [Value(prefix + v.name, v.type, v.value, v.where) for v in values]
        return out

    def apply(self, comp: Comp, var: str, value: Value) -> None:
        comp.values[var] = value  # later (and system-level) bindings replace earlier ones

    def component_data(self, comp: Comp) -> dict[str, Any]:
        variables = {v.name: v for v in comp.md.modelVariables}
        params: dict[str, Any] = {}
        start: dict[str, Any] = {}
        for name, value in comp.values.items():
            var = variables[name]
            if var.variability == "constant" or var.initial not in (*SETTABLE_INITIAL, None) \
                    or var.causality in ("independent", "calculatedParameter"):
                self.warnings.append(f"{self.file}: {value.where}: {comp.name}.{name} cannot "
                                     f"be set (causality {var.causality}, variability "
                                     f"{var.variability}, initial {var.initial}): ignored")
                continue
            x, why = to_fmu_value(value.value, var)
            if why:
                self.problems.append(Problem(self.file, value.where, f"{why} for {comp.name}."
                                             f"{name} ({var.type})", repr(value.value)))
                continue
            target = params if var.causality in ("parameter", "structuralParameter") else start
            target[name] = x
        out: dict[str, Any] = {"fmu": comp.fmu.as_posix()}
        if params:
            out["parameters"] = params
        if start:
            out["start"] = start
        if comp.step is not None:
            out["step"] = comp.step
        return out
