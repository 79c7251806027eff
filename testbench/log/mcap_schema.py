"""The MCAP log's JSON: the channels' JSON Schemas, the message templates, metadata values.

Used by :mod:`testbench.log.mcap_log` (the logger) and :mod:`testbench.log.review_read` (which
compares a log's schemas with what the logger writes). A message is
``{"inputs": {name: value}, "outputs": {name: value}}``, ``null`` for a non-finite value.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

_NUMBER = {"type": ["number", "null"]}  # null stands for NaN/inf: JSON has neither


def _jsonable(value: Any) -> Any:
    """``value`` as plain JSON data: non-finite floats become None, numpy becomes Python."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, (str, int, bool)):
        return value
    if isinstance(value, (np.ndarray, np.generic)):
        return _jsonable(value.tolist())
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return str(value)


def _dumps(value: Any) -> str:
    return json.dumps(_jsonable(value), separators=(",", ":"), allow_nan=False)


def flatten(data: dict[str, Any]) -> dict[str, str]:
    """Metadata values must be strings: non-strings are written as JSON."""
    return {str(k): v if isinstance(v, str) else _dumps(v) for k, v in data.items()}


def _number(v: float) -> str:
    return "%.17g" % v if math.isfinite(v) else "null"


def _field(info: Mapping[str, Any] | None) -> dict[str, Any]:
    """A number field; with the component's ``signal_info`` (an FMU's unit, description,
    min, max) as ``unit``, ``description`` (unit in brackets, which Foxglove shows) and
    ``x-min``/``x-max`` (annotations: a value out of range must not fail validation)."""
    if not info:
        return _NUMBER
    field: dict[str, Any] = dict(_NUMBER)
    unit, text = info.get("unit"), info.get("description")
    if unit:
        field["unit"] = unit
    if unit or text:
        field["description"] = " ".join(x for x in (f"[{unit}]" if unit else "", text or "") if x)
    for key in ("min", "max"):
        if info.get(key) is not None:
            field[f"x-{key}"] = info[key]
    return field


def _signals_schema(title: str, names: Sequence[str],
                    info: Mapping[str, Mapping[str, Any]] | None = None) -> dict[str, Any]:
    info = info or {}
    return {"type": "object", "title": title,
            "properties": {n: _field(info.get(n)) for n in names},
            "required": list(names), "additionalProperties": False}


def component_schema(name: str, inputs: Sequence[str], outputs: Sequence[str],
                     info: Mapping[str, Mapping[str, Any]] | None = None) -> dict[str, Any]:
    """The channel's JSON Schema; ``info`` is the component's ``signal_info``, if any."""
    return {
        "$schema": "http://json-schema.org/draft-07/schema#",
        "title": name, "type": "object",
        "properties": {"inputs": _signals_schema("inputs", inputs, info),
                       "outputs": _signals_schema("outputs", outputs, info)},
        "required": ["inputs", "outputs"], "additionalProperties": False,
    }


EVENT_SCHEMA: dict[str, Any] = {
    "$schema": "http://json-schema.org/draft-07/schema#",
    "title": "testbench.Event", "type": "object",
    "properties": {"t_ns": {"type": "integer"}, "kind": {"type": "string"},
                   "source": {"type": "string"}, "message": {"type": "string"},
                   "data": {"type": "object"}},
    "required": ["t_ns", "kind", "source", "message", "data"],
}


def _template(inputs: Sequence[str], outputs: Sequence[str], number: str) -> str:
    """A '%' template of one message with the names baked in and ``number`` per value."""
    def part(names: Sequence[str]) -> str:
        return ",".join(json.dumps(n).replace("%", "%%") + ":" + number for n in names)
    return '{"inputs":{' + part(inputs) + '},"outputs":{' + part(outputs) + "}}"


def as_bytes_template(template: str) -> bytes:
    """A ``%s`` template as a bytes one with ``%b`` for each number; ``%%`` (a literal ``%``
    of a signal name) stays, so a name holding ``%s`` is not taken for a number."""
    return re.sub(r"%%|%s", lambda m: "%%" if m.group() == "%%" else "%b", template).encode()


def _media_type(name: str) -> str:
    suffix = Path(name).suffix.lower()
    return {".toml": "application/toml", ".json": "application/json"}.get(suffix, "text/plain")
