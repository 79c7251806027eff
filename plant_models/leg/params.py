"""The leg's physical parameters from the command line: ``--set plant.P=VALUE`` items as
``analyze leg`` and ``synth leg-mu`` take them (rigs/leg/analyze.py,
controllers/mu_synthesis.py)."""

from __future__ import annotations

import math

from plant_models.leg import derive
from testbench.errors import InputError, Problem


def plant_sets(sets: list[str]) -> dict[str, float]:
    """``--set plant.P=VALUE`` items (``analyze leg``, ``synth leg-mu``: a changed leg) →
    {P: value}; one InputError listing every bad item."""
    out, problems = {}, []
    for item in sets:
        key, eq, text = item.partition("=")
        key = key.strip()
        name = key[len("plant."):] if key.startswith("plant.") else None
        if not eq or name not in derive.PARAMS:
            problems.append(Problem("--set", key or item, "plant.P=VALUE with P one of "
                                    + ", ".join(derive.PARAM_NAMES), repr(item)))
            continue
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if not math.isfinite(v) or (v <= 0 and name != "Lc1x"):
            problems.append(Problem("--set", key, "a finite number" +
                                    ("" if name == "Lc1x" else " > 0") +
                                    f" ({derive.PARAM_UNITS[name]})", repr(text.strip())))
            continue
        out[name] = v
    if problems:
        raise InputError(problems)
    return out
