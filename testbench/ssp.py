"""Read an SSP (System Structure and Parameterization, 1.0 or 2.0) package as a general-form
scenario: the same dict ``tomllib`` gives for a scenario file written in the form of
``CLI.md`` "Systems of any FMUs", plus the folder its FMU paths are relative to.

    from testbench.ssp import read_ssp
    sys = read_ssp("system.ssp")       # or an unpacked folder, or its SystemStructure.ssd
    sys.data   # {"run": {...}, "components": {NAME: {"fmu", "parameters", "start"}},
               #  "connections": [{"from": "a.y", "to": "b.u"}]}
    sys.base   # the folder sys.data's "fmu" paths are relative to (the unpacked package)

What is read from ``SystemStructure.ssd`` (the root system, flat):
- ``ssd:Component`` (FMUs, ``type`` application/x-fmu-sharedlibrary) with ``source``
  (a relative URI inside the package), ``implementation`` any or CoSimulation, and
  ``ssd:Connectors`` (name, kind, type); each connector is checked against the FMU's variables.
- ``ssd:Connection``: its direction comes from the connector kinds (output -> input), not from
  start/end. ``suppressUnitConversion="true"`` becomes ``allow_unit_mismatch = true``.
  Connections to the system's own connectors carry nothing in a flat system: skipped, warned.
- ``ssd:ParameterBinding`` on components and on the system (names ``component.variable``),
  from ``.ssv`` files (``source``) or inline ``ssd:ParameterValues``, with ``prefix``; later
  bindings win, and system bindings win over component ones (SSP 2.0, "ParameterBindings").
  A value lands in ``parameters`` for an FMU parameter, in ``start`` for any other variable.
  Names the FMU lacks are ignored, as the standard says, with a warning.
- ``ssd:DefaultExperiment`` ``stopTime`` -> ``run.stop_time``; the master step from the
  annotation ``com.opensimulationplatform`` ``osp:FixedStepAlgorithm baseStepSize`` (what
  libcosim reads and ``export-ssp`` writes), else the FMUs' common default step, else none
  (then ``--set run.step=H``).
- Ignored (no meaning for a run): geometry, ``ssd:GraphicalElements``, ``ssd:Units``,
  ``ssd:Enumerations``, annotations, ``ssc:MetaData``, ``ssc:Signature``.

Refused, exit 2, naming the file, the line and the element (the reader would otherwise run a
different system than the file describes): nested ``ssd:System``, signal dictionaries,
``ssd:ParameterMapping``, connection transformations, array connectors and indices, components
that are not FMUs or have no source, ``startTime`` other than 0, and any other SSP element it
does not know.
"""

from __future__ import annotations

import re
import sys
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import InputError, Problem
from .ssp_bindings import ReaderBase, Comp
from .ssp_package import Package, open_package, resolve
from .ssp_xml import OSP_NS, OSP_TYPE, TB_NS, TB_TYPE, XmlError, parse, qname, split, tag

FMU_TYPE = "application/x-fmu-sharedlibrary"
# connector kinds by the side of a connection they may stand on (SSP 2.0, "Allowed
# Connections", element to element); inout is a signal-dictionary kind, not an FMU's
SOURCE_KINDS = ("output", "local", "calculatedParameter", "constant")
DEST_KINDS = ("input", "parameter", "structuralParameter")
ATTACH_MAX = 16 << 20  # the run log attaches the package itself up to this size


@dataclass
class SspSystem:
    """An SSP read as general-form scenario data (see the module docstring)."""

    data: dict[str, Any]
    base: Path
    package: Package
    version: str
    warnings: list[str] = field(default_factory=list)


class _Reader(ReaderBase):
    """Reads the SSD of one package into an :class:`SspSystem`."""

    # ---------------------------------------------------------------- top level
    def read(self) -> SspSystem:
        try:
            self.doc = parse(self.pkg.ssd.read_bytes())
        except XmlError as e:
            raise InputError(Problem(self.file, f"line {e.line}" if e.line else "",
                                     "a well-formed SSD (XML)", str(e))) from None
        root = self.doc.root
        if root.tag != tag("ssd", "SystemStructureDescription"):
            raise InputError(Problem(self.file, self.doc.where(root), "the root element "
                                     "ssd:SystemStructureDescription in namespace "
                                     "http://ssp-standard.org/SSP1/SystemStructureDescription",
                                     qname(root.tag)))
        version = root.get("version", "")
        if version not in ("1.0", "2.0"):
            self.bad(root, "version 1.0 or 2.0", repr(version), "version")
        kids = self.children(root, {"ssd:System": None, "ssd:DefaultExperiment": None},
                             ("ssd:Units", "ssd:Enumerations", "ssd:Annotations",
                              "ssc:MetaData", "ssc:Signature"))
        systems = kids.get("ssd:System", [])
        if len(systems) != 1:
            raise InputError(self.problems + [Problem(self.file, self.doc.where(root),
                                                      "exactly one ssd:System",
                                                      str(len(systems)))])
        run = self.experiment(kids.get("ssd:DefaultExperiment", []))
        comps, connections = self.system(systems[0])
        if self.problems:
            raise InputError(self.problems)
        # the run's name (default log runs/NAME.mcap): the SSD's name, as a file name
        name = re.sub(r"[^\w.-]+", "_", root.get("name", "")).strip("._")
        run.setdefault("name", name or self.pkg.path.stem)
        if "step" not in run:
            steps = {float(c.md.defaultExperiment.stepSize) for c in comps.values()
                     if c.md.defaultExperiment and c.md.defaultExperiment.stepSize}
            if len(steps) == 1:
                run["step"] = steps.pop()
                self.warnings.append(f"{self.file}: no master step in the SSD (annotation "
                                     f"{OSP_TYPE}); using the FMUs' default step "
                                     f"{run['step']} s")
        data = {"run": run,
                "components": {c.name: self.component_data(c) for c in comps.values()},
                "connections": connections}
        return SspSystem(data, self.pkg.base, self.pkg, version, self.warnings)

    def experiment(self, els: list[ET.Element]) -> dict[str, Any]:
        run: dict[str, Any] = {}
        for el in els:
            for attr, key in (("startTime", None), ("stopTime", "stop_time")):
                text = el.get(attr)
                if text is None:
                    continue
                try:
                    x = float(text)
                except ValueError:
                    self.bad(el, "a number", repr(text), attr)
                    continue
                if key is None:
                    if x != 0.0:
                        self.bad(el, "startTime 0 (runs start at t = 0)", text, attr)
                else:
                    run[key] = x
            for ann in el.iter(tag("ssc", "Annotation")):
                if ann.get("type") == TB_TYPE:
                    for r in ann.iter(f"{{{TB_NS}}}Run"):
                        if r.get("algorithm") in ("gauss-seidel", "jacobi"):
                            run["algorithm"] = r.get("algorithm")
                        else:
                            self.bad(r, "algorithm gauss-seidel or jacobi",
                                     repr(r.get("algorithm")), "algorithm")
                if ann.get("type") != OSP_TYPE:
                    continue
                for alg in ann.iter(f"{{{OSP_NS}}}FixedStepAlgorithm"):
                    try:
                        run["step"] = float(alg.get("baseStepSize", ""))
                    except ValueError:
                        self.bad(alg, "a number", repr(alg.get("baseStepSize")),
                                 "baseStepSize")
        return run

    # ---------------------------------------------------------------- the system
    def system(self, sysel: ET.Element):
        kids = self.children(sysel, {
            "ssd:Connectors": None, "ssd:Elements": None, "ssd:Connections": None,
            "ssd:ParameterBindings": None,
            "ssd:SignalDictionaries": "a system without signal dictionaries"},
            ("ssd:ElementGeometry", "ssd:SystemGeometry", "ssd:GraphicalElements",
             "ssd:Annotations"))
        own = {}  # the system's own connectors
        for cs in kids.get("ssd:Connectors", []):
            own.update(self.connectors(cs, None))
        comps: dict[str, Comp] = {}
        for els in kids.get("ssd:Elements", []):
            for key, lst in self.children(els, {
                    "ssd:Component": None,
                    "ssd:System": "a flat system (components only): nest no ssd:System",
                    "ssd:SignalDictionaryReference": "a system without signal dictionaries",
            }).items():
                for c in lst:
                    comp = self.component(c)
                    if comp is None:
                        continue
                    if comp.name in comps:
                        self.bad(c, "a component name unique in its system", "a second "
                                 f"{comp.name!r}", f"name={comp.name!r}")
                    comps[comp.name] = comp
        connections = []
        for cs in kids.get("ssd:Connections", []):
            for c in self.children(cs, {"ssd:Connection": None}).get("ssd:Connection", []):
                conn = self.connection(c, comps, own)
                if conn:
                    connections.append(conn)
        for pb in kids.get("ssd:ParameterBindings", []):  # system level: wins over components
            for value in self.bindings(pb, None):
                comp, _, var = value.name.partition(".")
                if comp in comps and any(v.name == var for v in comps[comp].md.modelVariables):
                    self.apply(comps[comp], var, value)
                else:  # a flat system carries no values on its own connectors
                    self.warnings.append(f"{self.file}: system parameter {value.name!r} names "
                                         "no component variable: ignored")
        return comps, connections

    def connectors(self, cs: ET.Element, comp: str | None) -> dict[str, tuple[str, ET.Element]]:
        out = {}
        for c in self.children(cs, {"ssd:Connector": None}).get("ssd:Connector", []):
            name, kind = c.get("name"), c.get("kind")
            if not name or not kind:
                self.bad(c, "name and kind attributes", f"name={name!r} kind={kind!r}")
                continue
            for k in c:
                p, local = split(k.tag)
                if p == "ssc" and local == "Dimension" or p == "ssd" and local == "Dimension":
                    self.unsupported(k, "a scalar connector (name one element of an array, "
                                     "e.g. 'y[0]')", f"connector {name!r}")
                elif p == "ssd" and local not in ("ConnectorGeometry", "Annotations", "Clock"):
                    self.unsupported(k, "a type element (ssc:Real, ...)", f"connector {name!r}")
                elif p == "ssd" and local == "Clock":
                    self.unsupported(k, "a connector without clocks", f"connector {name!r}")
                elif p == "ssc" and local in ("Binary", "Clock"):
                    self.unsupported(k, "a connector of a numeric, Boolean, String or "
                                     "Enumeration type", f"connector {name!r}")
            if name in out:
                self.bad(c, "a connector name unique in its element", "a second one",
                         f"name={name!r}")
            out[name] = (kind, c)
        return out

    def component(self, el: ET.Element) -> Comp | None:
        import fmpy

        name = el.get("name") or ""
        where = f"name={name!r}"
        if not name or "." in name:
            self.bad(el, "a component name, not empty and without '.' (signals are named "
                     "COMPONENT.VARIABLE)", repr(name), where)
            return None
        typ = el.get("type", FMU_TYPE)
        if typ != FMU_TYPE:
            self.bad(el, f"a component of type {FMU_TYPE} (an FMU)", repr(typ), where)
            return None
        impl = el.get("implementation", "any")
        if impl not in ("any", "CoSimulation"):
            self.bad(el, "implementation any or CoSimulation", repr(impl), where)
        src = el.get("source")
        if src is None:
            self.bad(el, "a source (the FMU to run)", "none", where)
            return None
        fmu, why = resolve(self.pkg, src, self.pkg.ssd.parent)
        if fmu is None:
            self.bad(el, "a source naming an FMU inside the package", why, where)
            return None
        try:
            md = fmpy.read_model_description(str(fmu))
        except Exception as e:  # noqa: BLE001 - fmpy raises bare Exception on bad FMUs
            self.bad(el, "a source naming a readable FMU", f"{src}: {e}", where)
            return None
        kids = self.children(el, {"ssd:Connectors": None, "ssd:ParameterBindings": None},
                             ("ssd:ElementGeometry", "ssd:Annotations"))
        conns: dict[str, tuple[str, ET.Element]] = {}
        for cs in kids.get("ssd:Connectors", []):
            conns.update(self.connectors(cs, name))
        comp = Comp(name, fmu.relative_to(self.pkg.base.resolve()), md, conns)
        for ann in el.findall(f"{tag('ssd', 'Annotations')}/{tag('ssc', 'Annotation')}"):
            for hint in ann.iter(f"{{{OSP_NS}}}StepSizeHint"):
                try:
                    comp.step = float(hint.get("value", ""))
                except ValueError:
                    self.bad(hint, "a number", repr(hint.get("value")), "value")
        variables = {v.name: v for v in md.modelVariables}
        for cname, (kind, cel) in conns.items():
            var = variables.get(cname)
            if var is None:
                close = sorted(v for v in variables if v.lower().startswith(cname[:1].lower()))
                self.bad(cel, f"a variable of {src}", "no such variable (variables: " +
                         ", ".join(close or sorted(variables))[:300] + ")",
                         f"component {name!r}, connector {cname!r}")
            elif var.causality != kind and not (kind == "parameter" and
                                                var.causality == "structuralParameter"):
                self.bad(cel, f"kind {var.causality!r} (the causality of {cname} in {src})",
                         repr(kind), f"component {name!r}, connector {cname!r}")
        for pb in kids.get("ssd:ParameterBindings", []):
            for value in self.bindings(pb, comp):
                if value.name in variables:
                    self.apply(comp, value.name, value)
                else:
                    self.warnings.append(f"{self.file}: component {name!r}: parameter "
                                         f"{value.name!r} is no variable of {src}: ignored")
        return comp

    def connection(self, el: ET.Element, comps: dict[str, Comp], own: dict) -> dict | None:
        for c in el:
            p, local = split(c.tag)
            if p == "ssc" and local.endswith("Transformation"):
                self.unsupported(c, "a connection without transformation (the general form "
                                 "passes values unchanged)")
                return None
            if p is not None and not (p == "ssd" and local in ("ConnectionGeometry",
                                                                "Annotations")):
                self.unsupported(c, "ssd:ConnectionGeometry or ssd:Annotations")
        for attr in ("startIndices", "endIndices"):
            if el.get(attr) is not None:
                self.bad(el, "a connection of whole scalar connectors", f"{attr}="
                         f"{el.get(attr)!r}", attr)
                return None
        ends = []
        for side in ("start", "end"):
            elem, conn = el.get(f"{side}Element"), el.get(f"{side}Connector")
            detail = f"{side}Element={elem!r}, {side}Connector={conn!r}"
            if not conn:
                self.bad(el, f"a {side}Connector attribute", "none", detail)
                return None
            if elem is None:
                if conn not in own:
                    self.bad(el, "a connector of the system (" + ", ".join(sorted(own)) + ")",
                             f"unknown connector {conn!r}", detail)
                    return None
                ends.append((None, conn, own[conn][0]))
                continue
            if elem not in comps:
                self.bad(el, "an element of the system (" + ", ".join(sorted(comps)) + ")",
                         f"unknown element {elem!r}", detail)
                return None
            cs = comps[elem].connectors
            if conn not in cs:
                self.bad(el, f"a connector of {elem} (" + ", ".join(sorted(cs)) + ")",
                         f"unknown connector {conn!r}", detail)
                return None
            ends.append((elem, conn, cs[conn][0]))
        if ends[0][0] is None or ends[1][0] is None:
            self.warnings.append(f"{self.file}: {self.doc.where(el)}: a connection to the "
                                 "system's own connector carries nothing in a flat system: "
                                 "skipped")
            return None
        (e1, c1, k1), (e2, c2, k2) = ends
        if k1 in SOURCE_KINDS and k2 in DEST_KINDS:
            src, dst = f"{e1}.{c1}", f"{e2}.{c2}"
        elif k2 in SOURCE_KINDS and k1 in DEST_KINDS:
            src, dst = f"{e2}.{c2}", f"{e1}.{c1}"
        else:
            self.bad(el, "a connection from an output (or local, constant, calculated "
                     "parameter) to an input or parameter",
                     f"{e1}.{c1} ({k1}) and {e2}.{c2} ({k2})")
            return None
        out: dict[str, Any] = {"from": src, "to": dst}
        if el.get("suppressUnitConversion") in ("true", "1"):
            out["allow_unit_mismatch"] = True
        return out

def read_ssp(path: str | Path) -> SspSystem:
    """Read an ``.ssp`` package (or an unpacked folder, or its ``.ssd``) into general-form
    scenario data. Raises :class:`InputError` (exit 2) listing every problem found."""
    reader = _Reader(open_package(path))
    system = reader.read()
    if reader.problems:  # value conversions in component_data
        raise InputError(reader.problems)
    return system


def load_ssp(path: str | Path, sets: Sequence[str] = (), *, warn=None):
    """``testbench run SYSTEM.ssp``: read the package and load it as a general-form scenario
    (:func:`testbench.general.load_general`, with ``--set`` overrides as for a TOML file).
    ``warn(text)`` receives the reader's warnings (default: printed to stderr)."""
    from .general import load_general

    system = read_ssp(path)
    for w in system.warnings:
        (warn or _stderr)(f"warning: {w}")
    p = Path(path)
    attach = p.read_bytes() if p.is_file() and p.stat().st_size <= ATTACH_MAX else b""
    return load_general(system.data, system.base, str(path), sets, source_bytes=attach)


def _stderr(text: str) -> None:
    print(text, file=sys.stderr)
