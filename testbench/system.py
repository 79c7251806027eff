"""System: components, the connections between their signals, and the bus they share.

A signal is written ``component.signal``. Every input of every component must be driven
exactly once: by a connection from another component's output, or as an *external* input
that the scenario drives (disturbances). All wiring problems are collected and raised at
once as one :class:`~testbench.errors.InputError`.

The bus is one float64 array: first every component's outputs, in component order, then one
slot per external input. Each component gets integer index arrays into it, so a step is a
numpy gather (inputs) and scatter (outputs).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from .component import Component
from .errors import InputError, Problem


COMPONENT_EXPECTED = ("a Component (testbench/component.py): a str `name`, tuples of str "
                      "`inputs` and `outputs`, methods start, step, safe_stop, close")


def component_problem(obj: object) -> str | None:
    """What keeps ``obj`` from being a Component, shown as the "got" of a problem; None when
    it is one. Checked before a run, so a factory's mistake is bad input, not an
    AttributeError in the middle of wiring."""
    missing = [m for m in ("start", "step", "safe_stop", "close")
               if not callable(getattr(obj, m, None))]
    bad = []
    if not isinstance(getattr(obj, "name", None), str):
        bad.append("name")
    for attr in ("inputs", "outputs"):
        v = getattr(obj, attr, None)
        if not isinstance(v, (tuple, list)) or not all(isinstance(x, str) for x in v):
            bad.append(attr)
    if not missing and not bad:
        return None
    what = repr(obj) if isinstance(obj, (int, float, str, type(None))) else \
        f"a {type(obj).__name__}"
    parts = ([f"no method {', '.join(missing)}"] if missing else []) + \
        ([f"no valid {', '.join(bad)}"] if bad else [])
    return f"{what[:80]} ({'; '.join(parts)})"


@dataclass(frozen=True)
class Connection:
    source: str  # "component.output"
    target: str  # "component.input"

    @classmethod
    def parse(cls, text: str) -> "Connection":
        left, sep, right = text.partition("->")
        if not sep:
            raise ValueError(f"expected 'a.x -> b.y', got {text!r}")
        return cls(left.strip(), right.strip())


class System:
    """Components wired by connections; owns the bus layout.

    ``connections`` are ``Connection`` objects or strings ``"a.x -> b.y"``; ``externals``
    are input names (``"plant.d1"``) that the scenario drives.
    """

    def __init__(
        self,
        components: Sequence[Component],
        connections: Iterable[Connection | str] = (),
        externals: Iterable[str] = (),
        source: str = "<system>",
    ):
        self.components: tuple[Component, ...] = tuple(components)
        self.connections = tuple(
            c if isinstance(c, Connection) else Connection.parse(c) for c in connections
        )
        self.externals = tuple(externals)
        self.source = source
        self._check_and_layout()

    # ------------------------------------------------------------------ layout
    def _check_and_layout(self) -> None:
        problems: list[Problem] = []

        def bad(field: str, expected: str, found: str) -> None:
            problems.append(Problem(self.source, field, expected, found))

        by_name: dict[str, Component] = {}
        non_components = False
        for i, c in enumerate(self.components):
            why = component_problem(c)
            if why is not None:
                bad(f"components[{i}]", COMPONENT_EXPECTED, why)
                non_components = True
                continue
            if "." in c.name or not c.name:
                bad(f"components[{i}].name", "a non-empty name without dots", repr(c.name))
            if c.name in by_name:
                bad(f"components[{i}].name", "a unique component name", f"{c.name!r} twice")
            else:  # signals resolve against the first: a later namesake must not hide it
                by_name[c.name] = c
            for kind, names in (("inputs", c.inputs), ("outputs", c.outputs)):
                dup = {n for n in names if list(names).count(n) > 1}
                if dup:
                    bad(f"{c.name}.{kind}", "unique signal names", ", ".join(sorted(dup)))
        self._by_name = by_name

        def resolve(full: str, kind: str, field: str) -> bool:
            comp, dot, sig = full.partition(".")
            if not dot:
                bad(field, "'component.signal'", repr(full))
                return False
            c = by_name.get(comp)
            if c is None:
                bad(field, f"a component in {sorted(by_name)}", repr(comp))
                return False
            names = c.outputs if kind == "output" else c.inputs
            if sig not in names:
                bad(field, f"an {kind} of {comp} in {list(names)}", repr(sig))
                return False
            return True

        if non_components:  # their signals cannot be resolved: stop at what was found
            raise InputError(problems)
        drivers: dict[str, list[str]] = {}
        for i, conn in enumerate(self.connections):
            ok_src = resolve(conn.source, "output", f"connections[{i}].source")
            ok_dst = resolve(conn.target, "input", f"connections[{i}].target")
            if ok_src and ok_dst:
                drivers.setdefault(conn.target, []).append(conn.source)
        for i, ext in enumerate(self.externals):
            if resolve(ext, "input", f"externals[{i}]"):
                drivers.setdefault(ext, []).append("<scenario>")

        for c in self.components:
            for sig in dict.fromkeys(c.inputs):  # a duplicated name is reported once, above
                full = f"{c.name}.{sig}"
                d = drivers.get(full, [])
                if not d:
                    bad(full, "an input driven by a connection or the scenario", "nothing")
                elif len(d) > 1:
                    bad(full, "exactly one driver", " and ".join(d))
        if problems:
            raise InputError(problems)

        # bus: outputs in component order, then externals
        slot: dict[str, int] = {}
        for c in self.components:
            for sig in c.outputs:
                slot[f"{c.name}.{sig}"] = len(slot)
        for ext in self.externals:
            slot[ext] = len(slot)
        self.signal_names: tuple[str, ...] = tuple(slot)
        self.slot = slot
        self.size = len(slot)
        src_of = {conn.target: conn.source for conn in self.connections}
        self.in_idx: dict[str, np.ndarray] = {}
        self.out_idx: dict[str, np.ndarray] = {}
        for c in self.components:
            self.out_idx[c.name] = np.array(
                [slot[f"{c.name}.{s}"] for s in c.outputs], dtype=np.intp
            )
            self.in_idx[c.name] = np.array(
                [slot[src_of.get(f"{c.name}.{s}", f"{c.name}.{s}")] for s in c.inputs],
                dtype=np.intp,
            )
        self.external_idx = np.array([slot[e] for e in self.externals], dtype=np.intp)
        driven = set(src_of.values())
        self.unused_outputs = tuple(
            f"{c.name}.{s}" for c in self.components for s in c.outputs
            if f"{c.name}.{s}" not in driven
        )

    def component(self, name: str) -> Component:
        return self._by_name[name]

    def new_bus(self) -> np.ndarray:
        return np.zeros(self.size)

    def connection_table(self) -> str:
        """A printable table: each input, what drives it, and unused outputs."""
        rows = [("input", "driven by")]
        src_of = {conn.target: conn.source for conn in self.connections}
        for c in self.components:
            for s in c.inputs:
                full = f"{c.name}.{s}"
                rows.append((full, src_of.get(full, "scenario (external)")))
        w = max(len(r[0]) for r in rows)
        lines = [f"{a:<{w}}  <-  {b}" for a, b in rows]
        lines.insert(1, "-" * (w + 16))
        if self.unused_outputs:
            lines.append("unused outputs: " + ", ".join(self.unused_outputs))
        return "\n".join(lines)
