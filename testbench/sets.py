"""``--set KEY=VALUE`` items, as every loader reads them (testbench/scenario.py for a rig's
scenario, testbench/general.py for the general form): each item split into its key (section,
optional ``[N]`` index, name) and its value, parsed as TOML where it is TOML.

    problems: list[Problem] = []
    for s in set_items(sets, KEY_PATTERN, "run.stop_time or disturbance[0].amplitude", problems):
        s.section, s.index, s.name, parse_value(s.text)

An item that is not ``KEY=VALUE`` with a key the pattern matches becomes a problem on the
list in the order given (so a loader's own problems stay interleaved with them), not an item.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from .errors import Problem


@dataclass(frozen=True)
class SetItem:
    key: str  # as written, stripped: "disturbance[0].amplitude"
    section: str  # "disturbance"
    index: str | None  # "0", or None for a key without [N]
    name: str  # "amplitude"
    text: str  # the value as written, stripped


def parse_value(text: str) -> Any:
    """A ``--set`` value as TOML (``true``, ``1.5``, ``"s"``, ``[1, 2]``); else the bare text."""
    try:
        doc = tomllib.loads(f"v = {text}")
    except tomllib.TOMLDecodeError:
        return text
    return doc["v"] if list(doc) == ["v"] else text


def set_items(sets: Sequence[str], pattern: re.Pattern[str], example: str,
              problems: list[Problem]) -> Iterator[SetItem]:
    """The items of ``sets`` whose key ``pattern`` matches (groups ``section``, ``index``,
    ``key``); the others appended to ``problems`` ("KEY=VALUE with KEY like {example}")."""
    for item in sets:
        key, eq, text = item.partition("=")
        key = key.strip()
        m = pattern.match(key)
        if not eq or not m:
            problems.append(Problem("--set", key if eq else item, "KEY=VALUE with KEY like "
                                    + example, repr(item)))
            continue
        yield SetItem(key, m["section"], m["index"], m["key"], text.strip())


__all__ = ["SetItem", "parse_value", "set_items"]
