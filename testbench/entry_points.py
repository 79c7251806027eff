"""The installed packages' entry points of one group, without importing importlib.metadata.

``importlib.metadata`` pulls in email, zipfile, csv and friends (tens of ms at every
``testbench`` start: ``--help`` and ``validate`` list the registered rigs and controllers,
issue 18 §5). This reads the same files: for each ``*.dist-info`` / ``*.egg-info`` folder on
``sys.path`` its ``entry_points.txt`` (an INI file: ``[group]`` then ``name = value``),
the first distribution of a name on the path winning, as importlib.metadata does.

    from testbench.entry_points import entry_points
    entry_points("testbench.rigs")    # -> {"biped": "rigs.biped:RIG", "leg": "rigs.leg:RIG"}

A zipped or otherwise unusual path entry is left to importlib.metadata (the fallback).
"""

from __future__ import annotations

import functools
import os
import re
import sys

_SUFFIXES = (".dist-info", ".egg-info")


def _normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "_", name).lower()


@functools.cache
def _all() -> dict[str, dict[str, str]] | None:
    """group -> name -> value over every distribution; None when a path entry is not a
    plain folder (then importlib.metadata reads it)."""
    groups: dict[str, dict[str, str]] = {}
    seen: set[str] = set()
    for entry in sys.path:
        folder = entry or "."
        if not os.path.isdir(folder):
            if os.path.exists(folder):  # a zip or egg file on the path
                return None
            continue
        try:
            names = sorted(os.listdir(folder))
        except OSError:
            continue
        for n in names:
            if not n.endswith(_SUFFIXES):
                continue
            dist = _normalise(n.rsplit(".", 1)[0].split("-", 1)[0])
            if dist in seen:
                continue
            seen.add(dist)
            try:
                with open(os.path.join(folder, n, "entry_points.txt"), encoding="utf-8") as f:
                    text = f.read()
            except OSError:
                continue
            _parse(text, groups)
    return groups


def _parse(text: str, groups: dict[str, dict[str, str]]) -> None:
    group = None
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("[") and line.endswith("]"):
            group = line[1:-1].strip()
            continue
        name, eq, value = line.partition("=")
        if group is not None and eq:
            groups.setdefault(group, {}).setdefault(name.strip(), value.strip())


def entry_points(group: str) -> dict[str, str]:
    """name -> "module:attr" of the entry points in ``group``."""
    groups = _all()
    if groups is None:
        from importlib import metadata

        return {ep.name: ep.value for ep in metadata.entry_points(group=group)}
    return dict(groups.get(group, {}))


__all__ = ["entry_points"]
