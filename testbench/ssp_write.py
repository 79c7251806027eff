"""``testbench export-ssp SCENARIO.toml OUT.ssp``: a general-form scenario as an SSP package.

    from testbench.ssp_write import export_ssp
    export_ssp("scenarios/two_fmus.toml", "two_fmus.ssp")            # parameters in .ssv files
    export_ssp("scenarios/two_fmus.toml", "two_fmus.ssp", inline=True)  # inline in the SSD

The package holds ``SystemStructure.ssd`` (SSP 1.0 when every type fits 1.0, which FMI 2 FMUs
always do; 2.0 when an FMI 3 type such as Float32 or UInt64 needs it), the FMUs under
``resources/`` (one copy per distinct file), and per component with values a parameter set
``resources/NAME.ssv`` (or inline ``ssd:ParameterValues``). Each component declares a
connector for every input, output and parameter of its FMU (SSP requires at least those that
connections use), typed from the model description. The default experiment carries
``stopTime`` and the master step as the annotation libcosim and the OSP tools read
(``com.opensimulationplatform``: ``osp:FixedStepAlgorithm baseStepSize``); a component's own
step goes in ``osp:StepSizeHint``; the algorithm (Gauss-Seidel or Jacobi, which SSP has no
place for) in this project's annotation ``testbench.run``. :mod:`testbench.ssp` reads all of it
back, so export then run gives the trajectory of the TOML file.

Not carried: ``controller`` components (a Python controller is no FMU: exit 2), connections to
elements of FMI 3 arrays (SSP connectors name whole variables: exit 2), ``[[disturbance]]``
and ``[[criteria]]`` (SSP describes a system, not an experiment: a warning says they were
left out).
"""

from __future__ import annotations

import datetime as _dt
import os
import shutil
import tempfile
import tomllib
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .errors import InputError, Problem
from .ssp_package import ROOT_SSD
from .ssp_xml import NS, OSP_NS, OSP_TYPE, TB_NS, TB_TYPE, indent_xml, tag

for _p, _uri in (*NS.items(), ("osp", OSP_NS), ("tb", TB_NS)):
    ET.register_namespace(_p, _uri)

# FMI type -> (SSP 1.0 type, SSP 2.0 type); a None 1.0 entry needs SSP 2.0
_TYPES = {"Real": ("Real", "Real"), "Float64": ("Real", "Float64"), "Float32": (None, "Float32"),
          "Integer": ("Integer", "Integer"), "Int32": ("Integer", "Int32"),
          "Int8": (None, "Int8"), "UInt8": (None, "UInt8"), "Int16": (None, "Int16"),
          "UInt16": (None, "UInt16"), "UInt32": (None, "UInt32"), "Int64": (None, "Int64"),
          "UInt64": (None, "UInt64"), "Boolean": ("Boolean", "Boolean"),
          "String": ("String", "String"), "Enumeration": ("Enumeration", "Enumeration")}
CONNECTOR_CAUSALITIES = ("input", "output", "parameter", "structuralParameter")
# every component's parameter set has this one name: ecos applies the sets of one name, at
# init, across components (libcosim takes each component's first set, whatever its name)
PARAMETER_SET = "initialValues"


def _text(x: Any) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, float):
        return repr(x)  # shortest text that reads back to the same double
    return str(x)


class _Writer:
    def __init__(self, scenario: Path, data: dict[str, Any], inline: bool):
        self.scenario, self.data, self.inline = scenario, data, inline
        self.file = str(scenario)
        self.problems: list[Problem] = []
        self.warnings: list[str] = []
        self.version = "1.0"
        self.resources: dict[str, Path] = {}  # entry name -> file to copy
        self.ssv: dict[str, ET.Element] = {}  # entry name -> parameter set
        self.enumerations: dict[str, list[tuple[str, str]]] = {}  # type -> items
        self.connected: dict[str, set[str]] = {}  # component -> connected variables
        for c in data.get("connections", []):
            for end in (c["from"], c["to"]):
                comp, _, var = end.partition(".")
                self.connected.setdefault(comp, set()).add(var)

    def bad(self, field: str, expected: str, found: str) -> None:
        self.problems.append(Problem(self.file, field, expected, found))

    def type_of(self, fmi_type: str) -> tuple[str, str]:
        """(SSP 1.0 name or None, SSP 2.0 name) of an FMI type."""
        return _TYPES.get(fmi_type, (None, fmi_type))

    # ---------------------------------------------------------------- components
    def components(self) -> list[tuple[str, dict[str, Any], Any]]:
        import fmpy

        out = []
        for name, table in self.data.get("components", {}).items():
            path = Path(table["fmu"])
            path = path if path.is_absolute() else self.scenario.parent / path
            md = fmpy.read_model_description(str(path), validate=False)
            out.append((name, table, md))
        return out

    def resource(self, name: str, path: Path) -> str:
        """The package entry of FMU ``path`` (one copy per distinct file)."""
        real = path.resolve()
        for entry, p in self.resources.items():
            if p == real:
                return entry
        stem, n = path.stem, 1
        entry = f"resources/{stem}.fmu"
        while entry in self.resources:
            n += 1
            entry = f"resources/{stem}_{n}.fmu"
        self.resources[entry] = real
        return entry

    def component(self, elements: ET.Element, name: str, table: dict[str, Any], md) -> None:
        path = Path(table["fmu"])
        path = path if path.is_absolute() else self.scenario.parent / path
        el = ET.SubElement(elements, tag("ssd", "Component"), {
            "name": name, "type": "application/x-fmu-sharedlibrary",
            "source": self.resource(name, path)})
        variables = {v.name: v for v in md.modelVariables}
        cs = ET.SubElement(el, tag("ssd", "Connectors"))
        connected = self.connected.get(name, set())
        for v in md.modelVariables:
            if v.causality not in CONNECTOR_CAUSALITIES or getattr(v, "dimensions", None):
                continue  # arrays have no scalar connector; SSP needs none unless connected
            if v.type == "Enumeration" and v.name not in connected:
                continue  # libcosim refuses Enumeration connectors; SSP needs only connected ones
            v10, v20 = self.type_of(v.type)
            if v10 is None:
                self.version = "2.0"
            kind = "parameter" if v.causality == "structuralParameter" else v.causality
            c = ET.SubElement(cs, tag("ssd", "Connector"), {"name": v.name, "kind": kind})
            t = ET.SubElement(c, tag("ssc", v10 or v20))
            if v.type == "Enumeration" and v.declaredType is not None:
                t.set("name", v.declaredType.name)  # names an ssd:Enumerations entry
                self.enumerations[v.declaredType.name] = [(i.name, i.value)
                                                          for i in v.declaredType.items]
        values = {**table.get("parameters", {}), **table.get("start", {})}
        if values:
            pset = self.parameter_set(name, values, variables)
            pbs = ET.SubElement(el, tag("ssd", "ParameterBindings"))
            if self.inline:
                pb = ET.SubElement(pbs, tag("ssd", "ParameterBinding"))
                ET.SubElement(pb, tag("ssd", "ParameterValues")).append(pset)
            else:
                entry = f"resources/{name}.ssv"
                ET.SubElement(pbs, tag("ssd", "ParameterBinding"), {"source": entry})
                self.ssv[entry] = pset
        step = table.get("step")
        if step is None and table.get("divider") not in (None, 1):
            step = table["divider"] * float(self.data.get("run", {})["step"])
        if step is not None:
            ann = ET.SubElement(ET.SubElement(el, tag("ssd", "Annotations")),
                                tag("ssc", "Annotation"), {"type": OSP_TYPE})
            ET.SubElement(ann, f"{{{OSP_NS}}}StepSizeHint", {"value": _text(float(step))})

    def parameter_set(self, comp: str, values: dict[str, Any], variables) -> ET.Element:
        pset = ET.Element(tag("ssv", "ParameterSet"), {"version": self.version, "name": PARAMETER_SET})
        params = ET.SubElement(pset, tag("ssv", "Parameters"))
        for key, value in values.items():
            v = variables[key]
            if isinstance(value, list):
                self.bad(f"components.{comp}.{key}", "a scalar value (array parameters are "
                         "not exported)", repr(value))
                continue
            v10, v20 = self.type_of(v.type)
            p = ET.SubElement(params, tag("ssv", "Parameter"), {"name": key})
            text = _text(value)
            if v.type == "Enumeration":  # an SSV enumeration value is the item's name
                items = {int(i.value): i.name for i in v.declaredType.items}
                text = items.get(int(value), text)
            ET.SubElement(p, tag("ssv", v10 or v20), {"value": text})
        return pset

    # ---------------------------------------------------------------- the whole
    def build(self) -> ET.Element:
        run = self.data.get("run", {})
        comps = self.components()
        name = str(run.get("name") or self.scenario.stem)
        root = ET.Element(tag("ssd", "SystemStructureDescription"), {
            "name": name, "version": "1.0", "generationTool": f"testbench {_version()}",
            "generationDateAndTime": _dt.datetime.now(_dt.timezone.utc).strftime(
                "%Y-%m-%dT%H:%M:%SZ")})
        desc = run.get("description")
        system = ET.SubElement(root, tag("ssd", "System"), {"name": name})
        if desc:
            system.set("description", str(desc))
        elements = ET.SubElement(system, tag("ssd", "Elements"))
        for cname, table, md in comps:
            self.component(elements, cname, table, md)
        conns = self.data.get("connections", [])
        if conns:
            ce = ET.SubElement(system, tag("ssd", "Connections"))
            for i, c in enumerate(conns):
                (e1, _, c1), (e2, _, c2) = (c["from"].partition("."), c["to"].partition("."))
                for side, cn in (("from", c1), ("to", c2)):
                    if cn.endswith("]"):
                        self.bad(f"connections[{i}].{side}", "a whole variable (SSP connectors "
                                 "name scalar variables, not elements of FMI 3 arrays)",
                                 repr(c[side]))
                attrs = {"startElement": e1, "startConnector": c1, "endElement": e2,
                         "endConnector": c2}
                if c.get("allow_unit_mismatch"):
                    attrs["suppressUnitConversion"] = "true"
                ET.SubElement(ce, tag("ssd", "Connection"), attrs)
        if self.enumerations:
            enums = ET.SubElement(root, tag("ssd", "Enumerations"))
            for ename, items in self.enumerations.items():
                e = ET.SubElement(enums, tag("ssc", "Enumeration"), {"name": ename})
                for iname, ivalue in items:
                    ET.SubElement(e, tag("ssc", "Item"), {"name": iname, "value": str(ivalue)})
        de = ET.SubElement(root, tag("ssd", "DefaultExperiment"), {"startTime": "0"})
        if run.get("stop_time") is not None:
            de.set("stopTime", _text(float(run["stop_time"])))
        anns = ET.SubElement(de, tag("ssd", "Annotations"))
        if run.get("step") is not None:
            osp = ET.SubElement(anns, tag("ssc", "Annotation"), {"type": OSP_TYPE})
            ET.SubElement(ET.SubElement(osp, f"{{{OSP_NS}}}Algorithm"),
                          f"{{{OSP_NS}}}FixedStepAlgorithm", {"baseStepSize":
                                                               _text(float(run["step"]))})
        tb = ET.SubElement(anns, tag("ssc", "Annotation"), {"type": TB_TYPE})
        ET.SubElement(tb, f"{{{TB_NS}}}Run", {"algorithm": run.get("algorithm",
                                                                   "gauss-seidel")})
        root.set("version", self.version)
        for pset in self.ssv.values():
            pset.set("version", self.version)
        return root


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("testbench")
    except Exception:  # noqa: BLE001 - not installed: a checkout
        return "dev"


def export_ssp(scenario: str | Path, out: str | Path, *, inline: bool = False,
               sets: Sequence[str] = ()) -> list[str]:
    """Write the general-form ``scenario`` as the SSP package ``out``; returns warnings.

    The scenario is loaded and checked first, as ``testbench run`` would (so a package is
    only written for a system that runs); bad input raises :class:`InputError` (exit 2)."""
    from .scenario import load_scenario

    scenario = Path(scenario)
    try:
        raw = tomllib.loads(scenario.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        raw = {}  # load_scenario below reports it, as for testbench run
    comps = raw.get("components") if isinstance(raw.get("components"), dict) else {}
    ctl = [Problem(str(scenario), f"components.{n}", "an FMU component (fmu = PATH): an SSP "
                   "holds FMUs, not Python controllers", f"controller = {t['controller']!r}")
           for n, t in comps.items() if isinstance(t, dict) and "controller" in t]
    if ctl:
        raise InputError(ctl)
    sc = load_scenario(scenario, sets, general=True)  # every check of the general form
    if not getattr(sc, "general", False):
        raise InputError(Problem(str(scenario), "components", "a general-form scenario "
                                 "([components.NAME] tables)", "a leg or biped scenario"))
    for comp in sc.assembly.system.components:  # built for the checks, never started
        comp.close()
    data = raw
    _apply_loaded(data, sc)
    w = _Writer(scenario, data, inline)
    root = w.build()
    if w.problems:
        raise InputError(w.problems)
    left = [k for k in ("disturbance", "criteria") if data.get(k)]
    if left:
        w.warnings.append(f"{scenario}: {' and '.join(f'[[{k}]]' for k in left)} not in the "
                          "SSP (it describes the system, not the experiment)")
    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=out.name, suffix=".part", dir=out.parent)
    except OSError as e:
        raise InputError(Problem(str(out), "", "a writable path for the package",
                                 e.strerror or str(e))) from None
    os.close(fd)
    tmp = Path(name)
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr(ROOT_SSD, indent_xml(root))
            for entry, path in w.resources.items():
                zf.write(path, entry)
            for entry, pset in w.ssv.items():
                zf.writestr(entry, indent_xml(pset))
        shutil.move(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return w.warnings


def _apply_loaded(data: dict[str, Any], sc) -> None:
    """Write what the loader resolved into the raw table: ``--set`` overrides, the step and
    stop time (possibly from an FMU's default experiment), parameters routed to ``parameters``
    or ``start``."""
    run = data.setdefault("run", {})
    run.update(step=sc.run.step, stop_time=sc.run.stop_time, algorithm=sc.run.algorithm,
               name=sc.run.name)
    for name, desc in sc.components.items():
        table = data["components"].get(name)
        if table is None or "fmu" not in table:
            continue
        table["fmu"] = desc.get("path", table["fmu"])  # resolved against the scenario's folder
        table["parameters"] = dict(desc.get("parameters", {}))
        table["start"] = dict(desc.get("start", {}))
    data["connections"] = [{"from": w.source, "to": w.target,
                            **({"allow_unit_mismatch": True} if w.allow_unit_mismatch else {})}
                           for w in sc.wires]


def add_parser(sub) -> None:
    """``testbench export-ssp SCENARIO.toml OUT.ssp [--inline-parameters] [--set K=V]...``"""
    p = sub.add_parser("export-ssp", help="write a general-form scenario as an SSP package")
    p.add_argument("scenario", help="general-form scenario TOML file")
    p.add_argument("out", help="SSP package to write (.ssp)")
    p.add_argument("--inline-parameters", action="store_true",
                   help="parameter values inline in SystemStructure.ssd (default: one .ssv "
                   "file per component under resources/)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one scenario value before export (repeatable)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=_cmd)


def _cmd(args) -> int:
    import json
    import sys

    warnings = export_ssp(args.scenario, args.out, inline=args.inline_parameters,
                          sets=list(args.set or []))
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    if args.json:
        print(json.dumps({"outcome": "passed", "exit_code": 0, "scenario": args.scenario,
                          "ssp": args.out, "warnings": warnings}))
    else:
        print(f"{args.out}: written from {args.scenario}", file=sys.stderr)
    return 0
