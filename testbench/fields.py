"""Reading raw TOML tables with validation that collects every problem.

:class:`Checker` gathers :class:`~testbench.errors.Problem` objects for one file (a field
set by ``--set`` is reported against ``"--set"``); :class:`Table` wraps one raw table with
typed getters that report a bad value and return None, so a loader can read every field
before it decides to raise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from .errors import Problem

REQUIRED: Any = object()  # sentinel default: the key must be present


def show(value: Any) -> str:
    """How a found value is printed in a problem message."""
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean)"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, (int, float, str, list)):
        return repr(value)
    return f"a {type(value).__name__}"


class Checker:
    """Collects problems; knows which fields came from ``--set``."""

    def __init__(self, file: str, from_set: frozenset[str] = frozenset()):
        self.file = file
        self.from_set = from_set
        self.problems: list[Problem] = []
        self.warnings: list[str] = []  # accepted, but the user should hear what happens

    def warn(self, field: str, message: str) -> None:
        file = "--set" if field in self.from_set else self.file
        self.warnings.append(f"{file}: {field}: {message}")

    def bad(self, field: str, expected: str, found: str) -> None:
        file = "--set" if field in self.from_set else self.file
        self.problems.append(Problem(file, field, expected, found))

    def table(self, raw: Any, prefix: str, allowed: Sequence[str] | None) -> "Table":
        """Wrap one TOML table; report keys outside ``allowed`` (None: any key)."""
        if not isinstance(raw, dict):
            self.bad(prefix, "a table", show(raw))
            return Table(self, {}, prefix, missing_ok=True)
        if allowed is not None:
            for key in raw:
                if key not in allowed:
                    self.bad(f"{prefix}.{key}", "one of the keys " + ", ".join(allowed),
                             repr(key))
        return Table(self, raw, prefix)


class Table:
    """Typed getters over one raw table. A bad value is reported and read as None."""

    REQUIRED = REQUIRED

    def __init__(self, checker: Checker, raw: dict[str, Any], prefix: str,
                 missing_ok: bool = False):
        self.checker, self.raw, self.prefix = checker, raw, prefix
        self.missing_ok = missing_ok  # the table itself was bad: don't also list its keys

    def field(self, key: str) -> str:
        return f"{self.prefix}.{key}"

    def _get(self, key: str, default: Any, expected: str) -> tuple[bool, Any]:
        if key in self.raw:
            return True, self.raw[key]
        if default is REQUIRED:
            if not self.missing_ok:
                self.checker.bad(self.field(key), expected, "nothing (the key is required)")
            return False, None
        return False, default

    def number(self, key: str, default: Any = REQUIRED, *, gt: float | None = None,
               ge: float | None = None, le: float | None = None) -> float | None:
        expected = "a number" + "".join(
            f" {op} {b:g}" for op, b in ((">", gt), (">=", ge), ("<=", le)) if b is not None)
        present, v = self._get(key, default, expected)
        if not present:
            return v
        ok = (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
              and (gt is None or v > gt) and (ge is None or v >= ge)
              and (le is None or v <= le))
        if not ok:
            self.checker.bad(self.field(key), expected, show(v))
            return None
        return float(v)

    def integer(self, key: str, default: Any = REQUIRED, *, ge: int | None = None) -> int | None:
        expected = "an integer" + (f" >= {ge}" if ge is not None else "")
        present, v = self._get(key, default, expected)
        if not present:
            return v
        if not isinstance(v, int) or isinstance(v, bool) or (ge is not None and v < ge):
            self.checker.bad(self.field(key), expected, show(v))
            return None
        return v

    def string(self, key: str, default: Any = REQUIRED,
               choices: Sequence[str] | None = None) -> str | None:
        expected = ("one of " + ", ".join(repr(c) for c in choices)) if choices else "a string"
        present, v = self._get(key, default, expected)
        if not present:
            return v
        if not isinstance(v, str) or (choices is not None and v not in choices):
            self.checker.bad(self.field(key), expected, show(v))
            return None
        return v

    def boolean(self, key: str, default: Any = REQUIRED) -> bool | None:
        present, v = self._get(key, default, "true or false")
        if present and not isinstance(v, bool):
            self.checker.bad(self.field(key), "true or false", show(v))
            return None
        return v

    def strings(self, key: str, default: Any = REQUIRED) -> tuple[str, ...] | None:
        """A string or a non-empty list of strings."""
        expected = "a string or a non-empty list of strings"
        present, v = self._get(key, default, expected)
        if not present:
            return v
        if isinstance(v, str):
            return (v,)
        if isinstance(v, list) and v and all(isinstance(s, str) for s in v):
            return tuple(v)
        self.checker.bad(self.field(key), expected, show(v))
        return None


def array_of_tables(c: Checker, raw: dict[str, Any], section: str) -> list[Any]:
    """``raw[section]``, an array of tables ``[[section]]`` (missing: empty); a problem in
    ``c`` if it is something else."""
    items = raw.get(section, [])
    if not isinstance(items, list):
        c.bad(section, f"an array of tables [[{section}]]", show(items))
        return []
    return items
