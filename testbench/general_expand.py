"""A built system written out in the general form, for ``testbench validate --expand``.

:func:`expand` turns any :class:`~testbench.system.System` (a general-form scenario's, or the
leg's and biped's as :mod:`rigs.leg.assemble` builds them) into a JSON-able dict:
``components`` (each with ``fmu`` and its ``parameters``, ``controller``, or the Python class,
plus its bus ``inputs``, ``outputs`` and ``divider``), ``connections`` (``from``/``to``),
``external_inputs`` (what drives each input no connection drives: disturbances by label, or
the start value it holds) and ``unused_outputs``. :func:`to_toml` prints it as a scenario.
"""

from __future__ import annotations

import json
from pathlib import Path
from collections.abc import Sequence
from typing import Any

from . import schedule as _schedule
from .algorithm import Algorithm
from .system import System


def expand(system: System, algorithm: Algorithm, described: dict[str, dict[str, Any]],
           externals: dict[str, float] | None = None,
           disturbances: Sequence[_schedule.Disturbance] = ()) -> dict[str, Any]:
    """A built system in the general form: components (with their bus inputs and outputs
    and divider), connections, and what drives each external input. ``described`` gives
    what is known of a component beyond the system (its fmu or controller, parameters);
    any other component is named by its Python class."""
    dividers = {c.name: m for c, _, _, _, m in algorithm._plan}
    comps: dict[str, Any] = {}
    for c in system.components:
        d = dict(described.get(c.name) or _describe_python(c))
        d.update(inputs=list(c.inputs), outputs=list(c.outputs),
                 divider=int(dividers.get(c.name, 1)))
        comps[c.name] = d
    by_input: dict[str, list[str]] = {}
    for dist in disturbances:
        by_input.setdefault(dist.input, []).append(dist.label)
    ext = {}
    for e in system.externals:
        labels = by_input.get(e) or by_input.get(e.partition(".")[2])
        if labels:
            ext[e] = {"disturbance": labels}
        else:
            held = (externals or {}).get(e)
            ext[e] = {"start": held} if held is not None else {"disturbance": []}
    return {"run": {"step": algorithm.dt_ns * 1e-9, "algorithm": algorithm.kind},
            "components": comps,
            "connections": [{"from": x.source, "to": x.target} for x in system.connections],
            "external_inputs": ext, "unused_outputs": list(system.unused_outputs)}


def _describe_python(c: Any) -> dict[str, Any]:
    path = getattr(c, "path", None)
    if path is not None and hasattr(c, "model_description"):  # an FmuComponent
        return {"fmu": str(Path(path).resolve()),
                "parameters": dict(getattr(c, "parameters", {}))}
    t = type(c)
    return {"python": f"{t.__module__}:{t.__qualname__}"}


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float, str)):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}"
                                for k, x in v.items()) + " }"
    return json.dumps(str(v))


def to_toml(expanded: dict[str, Any]) -> str:
    """The expanded system as general-form TOML (inputs/outputs as comments)."""
    lines = ["[run]", f"step = {_toml_value(expanded['run']['step'])}",
             f"algorithm = {_toml_value(expanded['run']['algorithm'])}"]
    for name, d in expanded["components"].items():
        lines += ["", f"[components.{name}]"]
        for key in ("fmu", "controller", "python"):
            if key in d:
                lines.append(f"{key} = {_toml_value(d[key])}")
        for key in ("parameters", "start"):
            if d.get(key):
                lines.append(f"{key} = {_toml_value(d[key])}")
        if d.get("divider", 1) != 1:
            lines.append(f"divider = {d['divider']}")
        lines.append(f"# inputs: {', '.join(d['inputs']) or 'none'}")
        lines.append(f"# outputs: {', '.join(d['outputs']) or 'none'}")
    for conn in expanded["connections"]:
        lines += ["", "[[connections]]", f"from = {_toml_value(conn['from'])}",
                  f"to = {_toml_value(conn['to'])}"]
    if expanded["external_inputs"]:
        lines += ["", "# inputs no connection drives:"]
        for name, how in expanded["external_inputs"].items():
            what = (f"disturbance {', '.join(how['disturbance'])}" if how.get("disturbance")
                    else f"holds {how.get('start', 0.0)!r}")
            lines.append(f"#   {name}: {what}")
    return "\n".join(lines) + "\n"
