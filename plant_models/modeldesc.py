"""One variable list -> modelDescription.xml and the C value-reference header.

A model declares its FMU interface once, as a :class:`ModelSpec` of :class:`Var` entries
(``plant_models/<model>/fmu_spec.py``). From it this module writes both the XML and
``model_vars.h`` (the ``VR_*`` defines and tables the C framework reads), so the two cannot
disagree. Value reference = position in the list = index into ``ModelInstance.r``; the XML
index (1-based) is that plus one. All variables are FMI ``Real``.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal

import numpy as np

Causality = Literal["parameter", "input", "output", "local"]

#: SI base-unit exponents of every unit a model may use (FMI 2.0 UnitDefinitions)
UNITS: dict[str, dict[str, int]] = {
    "1": {},
    "s": {"s": 1},
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "kg": {"kg": 1},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "m/s2": {"m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "kg.m2": {"kg": 1, "m": 2},
}

_C_CAUSALITY = {"parameter": "CAUSALITY_PARAMETER", "input": "CAUSALITY_INPUT",
                "output": "CAUSALITY_OUTPUT", "local": "CAUSALITY_LOCAL"}


@dataclass(frozen=True)
class Var:
    """One Real variable.

    ``depends``: the knowns (inputs, states) this output or derivative depends on, for
    ModelStructure/Outputs and /Derivatives; ``init_depends``: the exact-initial knowns
    (parameters, inputs) it depends on during initialization. ``None`` means "all knowns",
    which FMI allows and which is always safe.
    """

    name: str
    causality: Causality
    unit: str
    description: str
    start: float | None = None
    derivative_of: str | None = None
    depends: tuple[str, ...] | None = None
    init_depends: tuple[str, ...] | None = None
    min: float | None = None  # FMI min (inclusive): the master refuses a value below it

    @property
    def variability(self) -> str:
        return "fixed" if self.causality == "parameter" else "continuous"

    @property
    def initial(self) -> str:
        return "exact" if self.causality in ("parameter", "input") else "calculated"

    @property
    def c_name(self) -> str:
        return c_ident(self.name)


def c_ident(name: str) -> str:
    """The C spelling of a variable name: der(theta1) -> der_theta1."""
    return re.sub(r"\W+", "_", name).strip("_")


@dataclass(frozen=True)
class ReferenceCase:
    """A reference run: parameter/input start values, held constant; sampled every interval."""

    start_values: dict[str, float]
    stop_time: float
    interval: float
    columns: tuple[str, ...]
    solve: Callable[["ReferenceCase"], np.ndarray]  # -> rows [time, *columns]


@dataclass(frozen=True)
class ModelSpec:
    """Everything build.py needs to turn one model folder into an FMU."""

    name: str                      # modelIdentifier and file name
    description: str
    folder: Path
    variables: tuple[Var, ...]
    c_files: tuple[str, ...]       # model-specific C sources and headers, in folder
    generated: tuple[tuple[str, str, Callable[[], object]], ...] = ()
    # ^ (header in folder, generator script in folder, function that rewrites the header)
    extra_inputs: tuple[Path, ...] = ()  # Python files whose change makes the FMU stale
    n_event_indicators: int = 0
    has_cs_step: bool = False
    has_event_update: bool = False
    default_experiment: tuple[float, float, float] = (0.0, 5.0, 1e-3)  # start, stop, step
    reference: ReferenceCase | None = None
    reference_csv: str = "reference.csv"

    def index(self, name: str) -> int:
        """1-based ScalarVariable index (the XML's way of pointing at a variable)."""
        for i, v in enumerate(self.variables):
            if v.name == name:
                return i + 1
        raise KeyError(f"{self.name}: no variable {name!r}")

    @property
    def states(self) -> tuple[str, ...]:
        return tuple(v.derivative_of for v in self.variables if v.derivative_of)


def check(spec: ModelSpec) -> None:
    """Raise ValueError listing every inconsistency of the variable list at once."""
    problems = []
    names = [v.name for v in spec.variables]
    c_names = [v.c_name for v in spec.variables]
    for label, seq in (("name", names), ("C identifier", c_names)):
        dup = sorted({n for n in seq if seq.count(n) > 1})
        if dup:
            problems.append(f"duplicate {label}s: {dup}")
    for v in spec.variables:
        if v.unit not in UNITS:
            problems.append(f"{v.name}: unit {v.unit!r} is not in modeldesc.UNITS")
        if (v.start is None) == (v.initial == "exact"):
            problems.append(f"{v.name}: start must be given exactly when initial is exact")
        for dep in (v.depends or ()) + (v.init_depends or ()) + ((v.derivative_of,) if v.derivative_of else ()):
            if dep not in names:
                problems.append(f"{v.name}: refers to unknown variable {dep!r}")
    if "internal_step" not in names:
        problems.append("the framework needs a parameter called internal_step")
    if problems:
        raise ValueError(f"{spec.name} variable list:\n  " + "\n  ".join(problems))


def _deps(spec: ModelSpec, names: tuple[str, ...] | None) -> dict[str, str]:
    if names is None:
        return {}
    return {"dependencies": " ".join(str(i) for i in sorted(spec.index(n) for n in names))}


def model_description_xml(spec: ModelSpec, guid: str, source_files: tuple[str, ...]) -> str:
    """The complete modelDescription.xml text (FMI 2.0, CS + ME)."""
    check(spec)
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0", "modelName": spec.name, "guid": guid,
        "description": spec.description, "generationTool": "plant_models/build.py",
        "variableNamingConvention": "flat",
        "numberOfEventIndicators": str(spec.n_event_indicators),
    })
    common = {"modelIdentifier": spec.name, "canNotUseMemoryManagementFunctions": "true",
              "canGetAndSetFMUstate": "false", "canSerializeFMUstate": "false",
              "providesDirectionalDerivative": "false"}
    me = ET.SubElement(root, "ModelExchange", {**common, "completedIntegratorStepNotNeeded": "true"})
    cs = ET.SubElement(root, "CoSimulation", {
        **common, "canHandleVariableCommunicationStepSize": "true",
        "canInterpolateInputs": "false", "maxOutputDerivativeOrder": "0",
        "canRunAsynchronuously": "false"})
    for kind in (me, cs):
        files = ET.SubElement(kind, "SourceFiles")
        for name in source_files:
            if name.endswith(".c"):
                ET.SubElement(files, "File", {"name": name})

    units = ET.SubElement(root, "UnitDefinitions")
    for unit in sorted({v.unit for v in spec.variables}):
        ET.SubElement(ET.SubElement(units, "Unit", {"name": unit}), "BaseUnit",
                      {k: str(e) for k, e in UNITS[unit].items()})
    cats = ET.SubElement(root, "LogCategories")
    ET.SubElement(cats, "Category", {"name": "logStatusError", "description": "errors"})
    ET.SubElement(cats, "Category", {"name": "logAll", "description": "everything"})
    start, stop, step = spec.default_experiment
    ET.SubElement(root, "DefaultExperiment",
                  {"startTime": repr(start), "stopTime": repr(stop), "stepSize": repr(step)})

    mv = ET.SubElement(root, "ModelVariables")
    for vr, v in enumerate(spec.variables):
        attrs = {"name": v.name, "valueReference": str(vr), "description": v.description,
                 "causality": v.causality, "variability": v.variability, "initial": v.initial}
        if v.causality == "input":
            del attrs["initial"]  # FMI 2.0: inputs take no initial attribute (always a start)
        sv = ET.SubElement(mv, "ScalarVariable", attrs)
        real = {"unit": v.unit}
        if v.start is not None:
            real["start"] = repr(float(v.start))
        if v.min is not None:
            real["min"] = repr(float(v.min))
        if v.derivative_of:
            real["derivative"] = str(spec.index(v.derivative_of))
        ET.SubElement(sv, "Real", real)

    ms = ET.SubElement(root, "ModelStructure")
    outputs = ET.SubElement(ms, "Outputs")
    for v in spec.variables:
        if v.causality == "output":
            ET.SubElement(outputs, "Unknown", {"index": str(spec.index(v.name)), **_deps(spec, v.depends)})
    ders = ET.SubElement(ms, "Derivatives")
    for v in spec.variables:
        if v.derivative_of:
            ET.SubElement(ders, "Unknown", {"index": str(spec.index(v.name)), **_deps(spec, v.depends)})
    # FMI 2.0: outputs, states and derivatives that are not initial="exact", by index
    state_names = set(spec.states)
    inits = ET.SubElement(ms, "InitialUnknowns")
    for v in spec.variables:
        if v.initial != "exact" and (v.causality == "output" or v.derivative_of or v.name in state_names):
            ET.SubElement(inits, "Unknown", {"index": str(spec.index(v.name)), **_deps(spec, v.init_depends)})
    ET.indent(root, space="  ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _c_double(x: float) -> str:
    if np.isnan(x):
        return "NAN"
    return repr(float(x))  # shortest round-trip text: C parses it to the same double


def vars_header(spec: ModelSpec, guid: str) -> str:
    """model_vars.h: VR defines for model.c; tables for the framework (FMU_FRAMEWORK_TABLES)."""
    check(spec)
    vs = spec.variables
    lines = [
        f"/* GENERATED by plant_models/build.py from {spec.name}'s variable list -- do not edit. */",
        "#ifndef MODEL_VARS_H", "#define MODEL_VARS_H", "",
        f'#define MODEL_IDENTIFIER_STR "{spec.name}"', f'#define MODEL_GUID "{guid}"',
        f"#define N_REALS {len(vs)}", f"#define N_STATES {len(spec.states)}",
        f"#define N_EVENT_INDICATORS {spec.n_event_indicators}",
        f"#define MODEL_HAS_CS_STEP {int(spec.has_cs_step)}",
        f"#define MODEL_HAS_EVENT_UPDATE {int(spec.has_event_update)}", "",
    ]
    lines += [f"#define VR_{v.c_name} {vr}  /* {v.name} [{v.unit}] {v.causality} */"
              for vr, v in enumerate(vs)]
    lines += ["", "#ifdef FMU_FRAMEWORK_TABLES",
              "enum { CAUSALITY_PARAMETER, CAUSALITY_INPUT, CAUSALITY_OUTPUT, CAUSALITY_LOCAL };",
              "static const double model_real_start[N_REALS] = {"]
    lines += [f"    {_c_double(np.nan if v.start is None else v.start)},  /* {v.name} */" for v in vs]
    lines += ["};", "static const unsigned char model_real_causality[N_REALS] = {"]
    lines += [f"    {_C_CAUSALITY[v.causality]}," for v in vs]
    lines += ["};", "static const char *const model_real_name[N_REALS] = {"]
    lines += [f'    "{v.name}",' for v in vs]
    ders = [v for v in vs if v.derivative_of]
    lines += ["};", "static const fmi2ValueReference model_state_vr[N_STATES] = {",
              "    " + ", ".join(f"VR_{c_ident(d.derivative_of)}" for d in ders),
              "};", "static const fmi2ValueReference model_derivative_vr[N_STATES] = {",
              "    " + ", ".join(f"VR_{d.c_name}" for d in ders), "};",
              "#endif", "", "#endif", ""]
    return "\n".join(lines)
