"""Parameter values of SSP: read an ``ssv:ParameterSet`` (an ``.ssv`` file or inline in a
``ssd:ParameterValues``) into named, typed values; turn a value into what an FMU variable takes.

Used by :mod:`testbench.ssp` (reading) and :mod:`testbench.ssp_write` (writing). Types
(SSP 2.0 "SSV", element Parameter): Real, Float64, Float32 -> float; Integer, Int8 … UInt64 ->
int; Boolean -> bool (``true``/``false``/``1``/``0``, as xs:boolean); String -> str;
Enumeration -> the item name (mapped to its number through the FMU's type definition).
A parameter with ``ssv:Dimension`` children is an array: its value is a space-separated list in
row-major order, returned as a list. Binary parameters are refused.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Any

from .errors import Problem
from .ssp_xml import Document, qname, split, tag

FLOATS = ("Real", "Float64", "Float32")
INTS = ("Integer", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64")
TYPES = (*FLOATS, *INTS, "Boolean", "String", "Enumeration")
IGNORED_TOP = ("Units", "Enumerations", "Annotations", "MetaData", "Signature")


@dataclass(frozen=True)
class Value:
    """One parameter of a parameter set: its name, SSP type, value and where it was read."""

    name: str
    type: str
    value: Any
    where: str  # "line 7 ssv:Parameter (name='mu')"


def _bool(text: str) -> bool:
    t = text.strip()
    if t in ("true", "1"):
        return True
    if t in ("false", "0"):
        return False
    raise ValueError(text)


def _scalar(typ: str, text: str) -> Any:
    if typ in FLOATS:
        return float(text)
    if typ in INTS:
        return int(text)
    if typ == "Boolean":
        return _bool(text)
    return text  # String, Enumeration (item name)


def read_parameter_set(doc: Document, el: ET.Element, file: str,
                       problems: list[Problem]) -> list[Value]:
    """The parameters of the ``ssv:ParameterSet`` ``el``; bad ones are added to ``problems``."""
    if el.tag != tag("ssv", "ParameterSet"):
        problems.append(Problem(file, doc.where(el), "an ssv:ParameterSet "
                                "(namespace http://ssp-standard.org/SSP1/"
                                "SystemStructureParameterValues)", qname(el.tag)))
        return []
    version = el.get("version")
    if version not in ("1.0", "2.0"):
        problems.append(Problem(file, doc.where(el, "version"), "version 1.0 or 2.0",
                                repr(version)))
    out: list[Value] = []
    seen: set[str] = set()
    for child in el:
        prefix, local = split(child.tag)
        if prefix is None:
            continue  # a foreign namespace: not SSP's business, not ours
        if child.tag == tag("ssv", "Parameters"):
            for p in child:
                if p.tag == tag("ssv", "Parameter"):
                    v = _parameter(doc, p, file, problems)
                    if v is not None:
                        if v.name in seen:
                            problems.append(Problem(file, v.where, "a parameter name unique "
                                                    "within its set", "a second one"))
                        seen.add(v.name)
                        out.append(v)
                elif split(p.tag)[0] is not None and split(p.tag)[1] != "Annotations":
                    problems.append(_unsupported(doc, p, file))
        elif local not in IGNORED_TOP:
            problems.append(_unsupported(doc, child, file))
    return out


def _unsupported(doc: Document, el: ET.Element, file: str) -> Problem:
    return Problem(file, doc.where(el), "an element this reader supports", "an unsupported "
                   f"{qname(el.tag)}")


def _parameter(doc: Document, p: ET.Element, file: str,
               problems: list[Problem]) -> Value | None:
    name = p.get("name")
    where = doc.where(p, f"name={name!r}")
    if not name:
        problems.append(Problem(file, doc.where(p), "a name attribute", "none"))
        return None
    typed = [c for c in p if split(c.tag)[0] == "ssv" and split(c.tag)[1] in TYPES]
    dims = [c for c in p if c.tag == tag("ssv", "Dimension")]
    others = [c for c in p if split(c.tag)[0] is not None and c not in typed and c not in dims
              and split(c.tag)[1] not in ("Annotations",)]
    for c in others:
        problems.append(Problem(file, doc.where(c, f"parameter {name!r}"), "one of ssv:" +
                                ", ssv:".join(TYPES), f"an unsupported {qname(c.tag)}"))
    if others:
        return None
    if len(typed) != 1:
        problems.append(Problem(file, where, "exactly one type element (" + ", ".join(TYPES) +
                                ")", f"{len(typed)}"))
        return None
    t = typed[0]
    typ = split(t.tag)[1]
    text = t.get("value")
    if text is None and typ == "String":
        vals = [v.text or "" for v in t if v.tag == tag("ssv", "Value")]
        text = vals[0] if len(vals) == 1 else None
        if len(vals) > 1:
            return Value(name, typ, vals, where)
    if text is None:
        problems.append(Problem(file, where, f"a value attribute on ssv:{typ}", "none"))
        return None
    try:
        if dims:
            value: Any = [_scalar(typ, x) for x in text.split()]
        else:
            value = _scalar(typ, text)
    except ValueError:
        problems.append(Problem(file, where, f"a value of type {typ}", repr(text)))
        return None
    return Value(name, typ, value, where)


def to_fmu_value(value: Any, var) -> tuple[Any, str | None]:
    """``value`` (from an SSV) as the FMU variable ``var`` (an fmpy ModelVariable) takes it,
    or (None, what was expected) when it does not fit."""
    t = var.type
    items = list(getattr(var.declaredType, "items", None) or []) if t == "Enumeration" else []

    def one(x):
        if t in ("Real", "Float64", "Float32"):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise TypeError("a number")
            return float(x)
        if t in INTS or t == "Enumeration":
            if isinstance(x, str) and t == "Enumeration":
                for it in items:
                    if it.name == x:
                        return int(it.value)
                raise TypeError("an item of " + (var.declaredType.name if var.declaredType
                                else "the enumeration") + ": " +
                                ", ".join(repr(i.name) for i in items))
            if isinstance(x, bool) or not isinstance(x, int):
                if isinstance(x, float) and x.is_integer():
                    return int(x)
                raise TypeError("an integer")
            return x
        if t == "Boolean":
            if isinstance(x, bool):
                return x
            if isinstance(x, int) and x in (0, 1):
                return bool(x)
            raise TypeError("a Boolean")
        if t == "String":
            return str(x)
        raise TypeError(f"a type this reader sets ({t} is not)")

    try:
        if isinstance(value, list):
            return [one(x) for x in value], None
        return one(value), None
    except TypeError as e:
        return None, str(e)
