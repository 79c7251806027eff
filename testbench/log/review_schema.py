"""What the log reader (testbench/log/review_read.py) makes of a channel's schema: whether it
is a testbench component's (JSON schema with ``inputs`` and ``outputs``), why a JSON channel's
schema is unusable (never defined, damaged), and the schema rebuilt from the field names of
its messages when it was lost."""

from __future__ import annotations

import json
from typing import Any

from mcap.records import Channel, Schema


def component_schema(schema: Schema | None) -> dict[str, Any] | None:
    """The JSON schema of a testbench component channel, or None if it is not one."""
    if schema is None or schema.encoding != "jsonschema":
        return None
    try:
        obj = json.loads(schema.data)
        props = obj["properties"]
        if {"inputs", "outputs"} <= set(props):
            return obj
    except (ValueError, KeyError, TypeError, UnicodeDecodeError):
        pass
    return None


def _schema_lost(schema: Schema | None, sid: int) -> str:
    """Why a JSON channel's schema is unusable, or "" if it is some other valid schema."""
    if sid == 0:
        return "it has no schema (id 0)"
    if schema is None:
        return f"its schema (id {sid}) is in no surviving record (damaged or lost)"
    if schema.encoding == "jsonschema":
        try:
            json.loads(schema.data)
        except (ValueError, UnicodeDecodeError):
            return f"its schema {schema.name!r} (id {sid}) is damaged: not JSON"
    return ""


def _rebuilt_schema(ch: Channel, cd) -> Schema:
    """A component schema from the field names the channel's messages hold (no units)."""
    from .mcap_log import component_schema as written

    doc = written(ch.topic.lstrip("/"), list(cd.inputs), list(cd.outputs), {})
    doc["description"] = "rebuilt by testbench review from the messages: the schema was lost"
    return Schema(id=ch.schema_id, data=json.dumps(doc).encode(), encoding="jsonschema",
                  name=ch.topic.lstrip("/"))
