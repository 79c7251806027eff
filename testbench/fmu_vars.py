"""An FMU's variables as bus signals, and typed value transfer between the bus and the FMU.

The bus is float64. Every FMI 2 / FMI 3 numeric type maps onto it: Real/Float64/Float32,
the integer types and Enumeration as numbers, Boolean as 0/1. An FMI 3 array variable is
flattened into one signal per element, ``y[0]``, ``y[1]``, … (row-major, FMI 3.0 §2.4.7.5).
String, Binary and Clock variables cannot go on the bus and are skipped (with one logging
warning naming them, by :func:`signals`).

:class:`TypedIO` moves a fixed list of signals between a float64 array and the FMU with one
fmiGet/fmiSet call per FMI type, through ctypes buffers and value-reference arrays built
once; per step it makes no Python lists. :func:`check_values` validates parameter and start
values against the model description (name, type, min/max, enumeration items) before
anything is instantiated.
"""

from __future__ import annotations

import ctypes
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import Problem

log = logging.getLogger("testbench.fmu")

# FMI type -> (ctypes element type, fmi2/fmi3 function suffix); None: not a bus type
_FMI2 = {"Real": (ctypes.c_double, "Real"), "Integer": (ctypes.c_int, "Integer"),
         "Enumeration": (ctypes.c_int, "Integer"), "Boolean": (ctypes.c_int, "Boolean")}
_FMI3 = {"Float64": (ctypes.c_double, "Float64"), "Float32": (ctypes.c_float, "Float32"),
         "Int8": (ctypes.c_int8, "Int8"), "UInt8": (ctypes.c_uint8, "UInt8"),
         "Int16": (ctypes.c_int16, "Int16"), "UInt16": (ctypes.c_uint16, "UInt16"),
         "Int32": (ctypes.c_int32, "Int32"), "UInt32": (ctypes.c_uint32, "UInt32"),
         "Int64": (ctypes.c_int64, "Int64"), "UInt64": (ctypes.c_uint64, "UInt64"),
         "Enumeration": (ctypes.c_int64, "Int64"), "Boolean": (ctypes.c_bool, "Boolean")}
FLOAT_TYPES = ("Real", "Float64", "Float32")


def bus_type(version: int, fmi_type: str) -> tuple[Any, str] | None:
    return (_FMI2 if version == 2 else _FMI3).get(fmi_type)


@dataclass(frozen=True)
class Signal:
    """One bus value: element ``index`` of variable ``var`` (0 for a scalar)."""

    name: str
    var: Any          # fmpy ModelVariable
    index: int


def size(var: Any) -> int:
    return int(np.prod(var.shape)) if getattr(var, "shape", None) else 1


def element_names(var: Any) -> list[str]:
    """``x`` for a scalar, ``y[0]``, ``y[1]``, … for an array (flat, row-major index)."""
    if not getattr(var, "shape", None):
        return [var.name]
    return [f"{var.name}[{i}]" for i in range(size(var))]


def select(md: Any, version: int, causality: str, names: Sequence[str] | None, where: str,
           who: str) -> tuple[list[Signal], list[Problem]]:
    """The signals ``names`` (an array variable's name stands for all its elements), or
    with None every numeric variable of ``causality`` (warning once of the rest)."""
    default = signals(md, causality, version, who, warn=names is None)
    if names is None:
        return default, []
    index = signal_index(md, version)
    by_var: dict[str, list[Signal]] = {}
    for s in index.values():
        by_var.setdefault(s.var.name, []).append(s)
    chosen, problems = [], []
    for n in names:
        found = [index[n]] if n in index else by_var.get(n, [])
        if not found or found[0].var.causality != causality:
            problems.append(Problem(where, n, f"a numeric {causality} of the FMU "
                                    f"({', '.join(x.name for x in default) or 'it has none'})",
                                    found[0].var.causality if found else "no such variable"))
        chosen += found
    return chosen, problems


def signals(md: Any, causality: str, version: int, who: str, warn: bool = True
            ) -> list[Signal]:
    """Every bus-typed variable of ``causality`` in model-description order, flattened.
    Variables of other types are skipped with one warning naming them all."""
    out, skipped = [], []
    for v in md.modelVariables:
        if v.causality != causality:
            continue
        if bus_type(version, v.type) is None:
            skipped.append(f"{v.name} ({v.type})")
            continue
        out += [Signal(n, v, i) for i, n in enumerate(element_names(v))]
    if skipped and warn:
        log.warning("%s: %s %s skipped: not numbers (the bus carries numbers only)", who,
                    causality + "s", ", ".join(skipped))
    return out


def signal_index(md: Any, version: int) -> dict[str, Signal]:
    """Every bus-typed variable element by its bus name."""
    return {s.name: s for v in md.modelVariables if bus_type(version, v.type)
            for s in (Signal(n, v, i) for i, n in enumerate(element_names(v)))}


def _attr(v: Any, name: str) -> Any:
    x = getattr(v, name, None)
    if x is None and getattr(v, "declaredType", None) is not None:
        x = getattr(v.declaredType, name, None)
    return x


def bounds(v: Any) -> tuple[float | None, float | None]:
    lo, hi = _attr(v, "min"), _attr(v, "max")
    return (None if lo is None else float(lo)), (None if hi is None else float(hi))


def info(v: Any) -> dict[str, Any]:
    """unit, description, min, max, type, causality, variability of one variable."""
    lo, hi = bounds(v)
    return {"unit": _attr(v, "unit"), "description": v.description, "min": lo, "max": hi,
            "type": v.type, "causality": v.causality, "variability": v.variability}


def start_values(v: Any) -> list[float]:
    """The variable's start attribute as numbers, one per element (0 where none)."""
    n = size(v)
    s = v.start
    if s is None:
        return [0.0] * n
    parts = str(s).split()
    vals = [1.0 if p == "true" else 0.0 if p == "false" else float(p) for p in parts]
    return (vals * n)[:n] if len(vals) == 1 else vals[:n] + [0.0] * (n - len(vals))


# ------------------------------------------------------------------- value checking
#: per float type, the largest magnitude whose square is finite (sqrt of the type's largest
#: value): a parameter or start value beyond it, where the model description declares no
#: bound, overflows in the first product the model forms (1e300 * 1e300 = inf)
_SQRT_MAX = {"Real": 1.3407807929942596e154, "Float64": 1.3407807929942596e154,
             "Float32": 1.844674352395373e19}


def _as_number(value: Any, v: Any) -> tuple[float | str | None, str]:
    """(converted value, '') or (None, what was wrong)."""
    t = v.type
    if t == "String":
        return (value, "") if isinstance(value, str) else (None, "a string")
    if t == "Boolean":
        if isinstance(value, bool) or value in (0, 1):
            return float(bool(value)), ""
        return None, "true/false (or 0/1)"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        if t == "Enumeration" and isinstance(value, str) and v.declaredType is not None:
            for item in v.declaredType.items:
                if item.name == value:
                    return float(item.value), ""
        return None, "a number"
    x = float(value)
    if t in FLOAT_TYPES:
        return (x, "") if not math.isnan(x) else (None, "a number (not NaN)")
    if not x.is_integer():
        return None, "an integer"
    if t == "Enumeration" and v.declaredType is not None and v.declaredType.items:
        ok = {int(i.value) for i in v.declaredType.items}
        if int(x) not in ok:
            names = ", ".join(f"{i.value} ({i.name})" for i in v.declaredType.items)
            return None, f"one of the enumeration's items {names}"
    return x, ""


def check_values(where: str, md: Any, version: int, values: Mapping[str, Any],
                 allowed: Sequence[str], table: str) -> tuple[list[Problem], dict[Any, list]]:
    """Check name -> value settings for variables of the ``allowed`` causalities (a name is
    a variable, or ``name[i]`` an element of an array; an array takes a sequence). Returns
    (problems, {variable: per-element values, None where unchanged})."""
    by_name = {v.name: v for v in md.modelVariables}
    problems: list[Problem] = []
    out: dict[Any, list] = {}
    for key, value in values.items():
        field = f"{table}.{key}"
        name, idx = key, None
        if key.endswith("]") and "[" in key and key not in by_name:
            name, _, rest = key.partition("[")
            idx = int(rest[:-1]) if rest[:-1].isdigit() else -1
        v = by_name.get(name)
        if v is None or v.causality not in allowed:
            known = sorted(x.name for x in md.modelVariables if x.causality in allowed)
            problems.append(Problem(where, field, f"a variable of the FMU with causality "
                                    f"{'/'.join(allowed)}: {', '.join(known) or 'none'}",
                                    "no such variable" if v is None else v.causality))
            continue
        if v.variability == "constant" or (v.causality != "input" and v.initial == "calculated"):
            problems.append(Problem(where, field, "a variable whose start value can be set",
                                    f"{v.variability} {v.causality} (initial = {v.initial})"))
            continue
        n = size(v)
        if idx is not None:
            if not 0 <= idx < n:
                problems.append(Problem(where, field, f"an element {name}[0..{n - 1}]",
                                        repr(key)))
                continue
            items = {idx: value}
        elif n > 1 or isinstance(value, (list, tuple)):
            seq = list(value) if isinstance(value, (list, tuple)) else [value]
            if len(seq) != n:
                problems.append(Problem(where, field, f"{n} values (shape {v.shape})",
                                        f"{len(seq)}"))
                continue
            items = dict(enumerate(seq))
        else:
            items = {0: value}
        lo, hi = bounds(v)
        slot = out.setdefault(v, [None] * n)
        for i, raw in items.items():
            x, why = _as_number(raw, v)
            label = field if len(items) == 1 else f"{field}[{i}]"
            if x is None:
                problems.append(Problem(where, label, f"{why} ({v.type})", repr(raw)))
            elif isinstance(x, float) and ((lo is not None and x < lo) or
                                           (hi is not None and x > hi)):
                rng = "[{}, {}]".format("-inf" if lo is None else f"{lo:g}",
                                        "inf" if hi is None else f"{hi:g}")
                problems.append(Problem(where, label, f"a value in {rng} (min/max in the "
                                        "model description)", f"{raw!r}"))
            elif isinstance(x, float) and v.type in FLOAT_TYPES and not (
                    -_SQRT_MAX[v.type] <= x <= _SQRT_MAX[v.type]) and (
                    (x > 0 and (hi is None or hi == math.inf)) or
                    (x < 0 and (lo is None or lo == -math.inf))):
                problems.append(Problem(where, label, f"a value within "
                                        f"±{_SQRT_MAX[v.type]:.3g}, whose square is a finite "
                                        f"{v.type} (beyond it the model's products overflow; "
                                        "the model description declares no min/max)",
                                        f"{raw!r}"))
            else:
                slot[i] = x
    return problems, out


# ------------------------------------------------------------------- typed transfer
class TypedIO:
    """Moves ``sigs`` between a float64 array (in ``sigs`` order) and the FMU.

    One group per FMI function (Real, Integer, Float32, …): its value references, one
    ctypes buffer holding every element of its variables, and the positions of the selected
    elements in the buffer and in the float64 array. A buffer starts from the variables'
    start values, so array elements not on the bus keep them."""

    def __init__(self, dll: Any, version: int, sigs: Sequence[Signal], get: bool):
        prefix = ("fmi2" if version == 2 else "fmi3") + ("Get" if get else "Set")
        self.version = version
        groups: dict[str, dict] = {}
        for pos, s in enumerate(sigs):
            ctype, suffix = bus_type(version, s.var.type)
            g = groups.setdefault(suffix, {"ctype": ctype, "vars": {}, "sel": []})
            g["vars"].setdefault(s.var.valueReference, s.var)
            g["sel"].append((s, pos))
        self.groups = []
        for suffix, g in groups.items():
            variables = list(g["vars"].values())
            offset, off = {}, 0
            for v in variables:
                offset[v.valueReference] = off
                off += size(v)
            buf = (g["ctype"] * off)()
            view = np.ctypeslib.as_array(buf) if off else np.zeros(0)
            view[:] = [c for v in variables for c in start_values(v)]
            vr = (ctypes.c_uint * len(variables))(*[v.valueReference for v in variables])
            buf_idx = np.array([offset[s.var.valueReference] + s.index for s, _ in g["sel"]],
                               dtype=np.intp)
            io_idx = np.array([p for _, p in g["sel"]], dtype=np.intp)
            self.groups.append(_Group(getattr(dll, prefix + suffix), vr, len(variables), buf,
                                      off, view, _slice(buf_idx, off), _slice(io_idx, None),
                                      suffix))
        self.direct = False
        self.single = (self.groups[0] if len(self.groups) == 1 and
                       isinstance(self.groups[0].buf_idx, slice) and
                       self.groups[0].buf_idx == slice(0, self.groups[0].n) else None)

    def call(self, comp: Any, g: "_Group") -> int:
        if self.version == 2:
            return g.fn(comp, g.vr, g.nvr, g.buf)
        return g.fn(comp, g.vr, g.nvr, g.buf, g.n)

    def read(self, comp: Any, out: np.ndarray) -> tuple[int, str]:
        """Get every group into ``out``; returns (worst status, function of it). With
        ``direct`` set, ``out`` is the single group's own buffer: nothing to copy."""
        worst, where = 0, ""
        for g in self.groups:
            st = self.call(comp, g)
            if st > worst:
                worst, where = st, g.name
            if not self.direct:
                out[g.io_idx] = g.view[g.buf_idx]
        return worst, where

    def write(self, comp: Any, u: np.ndarray) -> tuple[int, str]:
        """Set every group from ``u``: floats as they are, Booleans as u != 0, integers
        rounded to nearest. With slice indices no array is allocated."""
        worst, where = 0, ""
        for g in self.groups:
            if g.kind == "float":
                g.view[g.buf_idx] = u[g.io_idx]
            elif g.kind == "bool":
                np.not_equal(u[g.io_idx], 0.0, out=g.scratch_bool)
                g.view[g.buf_idx] = g.scratch_bool
            else:
                np.rint(u[g.io_idx], out=g.scratch)
                g.view[g.buf_idx] = g.scratch
            st = self.call(comp, g)
            if st > worst:
                worst, where = st, g.name
        return worst, where


@dataclass
class _Group:
    fn: Any
    vr: Any
    nvr: int
    buf: Any
    n: int
    view: np.ndarray
    buf_idx: slice | np.ndarray
    io_idx: slice | np.ndarray
    suffix: str
    kind: str = "float"
    scratch: np.ndarray | None = None
    scratch_bool: np.ndarray | None = None

    def __post_init__(self) -> None:
        m = len(range(self.n)[self.buf_idx]) if isinstance(self.buf_idx, slice) else \
            len(self.buf_idx)
        self.kind = ("float" if self.suffix in ("Real", "Float64", "Float32") else
                     "bool" if self.suffix == "Boolean" else "int")
        self.scratch = np.zeros(m)
        self.scratch_bool = np.zeros(m, dtype=bool)

    @property
    def name(self) -> str:
        return getattr(self.fn, "__name__", self.suffix)


def _slice(idx: np.ndarray, total: int | None) -> slice | np.ndarray:
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


__all__ = ["Signal", "TypedIO", "bounds", "bus_type", "check_values", "element_names",
           "info", "select", "signal_index", "signals", "size", "start_values"]
