"""Checks of a general-form system before it runs: connections, steps, feedthrough cycles.

Every function reports into a :class:`~testbench.fields.Checker` (so all problems of a file
come out at once, exit 2) and returns what it could resolve:

- :func:`check_connections`: each ``[[connections]]`` entry names an existing
  ``COMPONENT.VARIABLE`` (else the candidates are listed), ``from`` an output and ``to`` an
  input the master carries, one driver per input, equal types (Real, Integer, Boolean, …)
  and equal units when both sides state one (unless ``allow_unit_mismatch = true``);
- :func:`check_steps`: a component's communication step (the run's step times its divider)
  is one its FMU can take — a whole multiple of FMI 3's ``fixedInternalStepSize``; for an FMU
  with ``canHandleVariableCommunicationStepSize = false``, the step its default experiment
  states (an FMU that cannot vary its step is run at the one it was built for) and a run of
  whole steps;
- :func:`check_cycles`: under Gauss-Seidel, no loop of direct feedthrough (an algebraic
  loop: every output on it depends on the input before it in the same step, so whichever
  component steps first reads a value one step old, and the result depends on the order).
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping, Sequence, Set
from dataclasses import dataclass

from .fields import Checker
from .general_ports import Ports


@dataclass(frozen=True)
class Wire:
    """One checked connection: ``source`` drives ``target`` (both ``component.signal``)."""

    index: int
    source: str
    target: str
    allow_unit_mismatch: bool = False


def _a(word: str) -> str:
    return ("an " if word[:1].lower() in "aeiou" else "a ") + word


def _candidates(name: str, names: Sequence[str], limit: int = 12) -> str:
    """A short list of what ``name`` could have meant: close matches first, then the rest."""
    if not names:
        return "none"
    close = difflib.get_close_matches(name, names, n=5, cutoff=0.5)
    rest = [n for n in names if n not in close]
    shown = close + rest[: max(0, limit - len(close))]
    more = len(names) - len(shown)
    return ", ".join(shown) + (f" (and {more} more)" if more > 0 else "")


def _resolve(text: object, want: str, field: str, ports: Mapping[str, Ports],
             c: Checker, unbuilt: Set[str] = frozenset()) -> tuple[str, str] | None:
    """``(component, signal)`` for a ``COMPONENT.VARIABLE`` that is a bus ``want``
    ("input" or "output"), else None with the problem reported."""
    if not isinstance(text, str) or "." not in text:
        c.bad(field, "'COMPONENT.VARIABLE'", repr(text))
        return None
    comp, _, var = text.partition(".")
    p = ports.get(comp)
    if p is None and comp in unbuilt:  # its own problem is reported: say nothing more here
        return None
    if p is None:
        c.bad(field, f"a component: {_candidates(comp, list(ports))}", repr(comp))
        return None
    bus = list(dict.fromkeys([*(p.bus_outputs if want == "output" else p.bus_inputs),
                              *(n for n, q in p.ports.items() if q.causality == want)]))
    port = p.lookup(var, want)
    if port is None:
        c.bad(field, f"an {want} of {comp}: {_candidates(var, bus)}", repr(var))
        return None
    if port.causality != want:
        if port.causality in ("input", "output"):
            c.bad(field, f"an {want} of {comp} (the {'source' if want == 'output' else 'target'}"
                  f" of a connection): {_candidates(var, bus)}",
                  f"{text!r}, which is an {port.causality}")
        else:
            c.bad(field, f"an {want} of {comp}: {_candidates(var, bus)}",
                  f"{text!r}, a {port.causality} variable")
        return None
    return comp, var


def check_connections(items: Sequence[object], ports: Mapping[str, Ports], c: Checker,
                      unbuilt: Set[str] = frozenset()) -> list[Wire]:
    """The ``[[connections]]`` tables, checked (module docstring). ``unbuilt``: components
    that exist but could not be built (their problems are reported already)."""
    wires: list[Wire] = []
    driver: dict[str, int] = {}
    for i, raw in enumerate(items):
        prefix = f"connections[{i}]"
        if not isinstance(raw, dict):
            c.bad(prefix, "a table with from and to", repr(raw))
            continue
        t = c.table(raw, prefix, ("from", "to", "allow_unit_mismatch"))
        allow = t.boolean("allow_unit_mismatch", False)
        src = _resolve(raw.get("from"), "output", t.field("from"), ports, c, unbuilt) \
            if "from" in raw else t.string("from")
        dst = _resolve(raw.get("to"), "input", t.field("to"), ports, c, unbuilt) \
            if "to" in raw else t.string("to")
        if not isinstance(src, tuple) or not isinstance(dst, tuple) or allow is None:
            continue
        s_name, d_name = ".".join(src), ".".join(dst)
        if d_name in driver:
            first = wires[driver[d_name]] if driver[d_name] < len(wires) else None
            by = f"connections[{first.index}] ({first.source})" if first else "another entry"
            c.bad(t.field("to"), f"an input with one driver ({d_name} is already driven by "
                  f"{by})", f"a second driver {s_name}")
            continue
        sp = ports[src[0]].lookup(src[1], "output")
        dp = ports[dst[0]].lookup(dst[1], "input")
        if sp.kind != dp.kind:
            c.bad(prefix, f"{_a(sp.type)} input for the {sp.type} output {s_name} (types "
                  "must agree)", f"{d_name}, {_a(dp.type)}")
            continue
        if sp.unit and dp.unit and sp.unit != dp.unit and not allow:
            c.bad(prefix, f"the unit of {s_name} ({sp.unit!r}) at {d_name}, or "
                  "allow_unit_mismatch = true on this connection", f"{dp.unit!r}")
            continue
        off = [(f, n, p) for f, n, p in (("from", s_name, sp), ("to", d_name, dp))
               if not p.on_bus]
        for f, n, p in off:  # in the model description, not carried by the FMU adapter
            c.bad(t.field(f), f"a variable the master carries on the bus (its {p.type} "
                  "variables are not)", repr(n))
        if off:
            continue
        driver[d_name] = len(wires)
        wires.append(Wire(i, s_name, d_name, bool(allow)))
    return wires


def check_steps(ports: Mapping[str, Ports], mds: Mapping[str, object],
                dt_ns: int | None, n_steps: int | None, dividers: Mapping[str, int],
                c: Checker) -> None:
    """Each FMU's communication step is one it can take (module docstring)."""
    if dt_ns is None:
        return
    for name, md in mds.items():
        cs = getattr(md, "coSimulation", None)
        if cs is None:
            continue
        m = dividers.get(name, 1)
        h = dt_ns * m * 1e-9
        field = f"components.{name}"
        fixed = getattr(cs, "fixedInternalStepSize", None)
        if fixed:
            fixed = float(fixed)
            ratio = h / fixed
            if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
                c.bad(f"{field}.step", f"a whole multiple of the FMU's fixedInternalStepSize "
                      f"{fixed:g} s", f"a step of {h:g} s")
        if getattr(cs, "canHandleVariableCommunicationStepSize", True) in (False, "false"):
            de = getattr(md, "defaultExperiment", None)
            want = getattr(de, "stepSize", None) if de is not None else None
            if want is not None and not math.isclose(float(want), h, rel_tol=1e-9):
                c.bad(f"{field}.step", f"the FMU's own step {float(want):g} s (its "
                      "canHandleVariableCommunicationStepSize is false)", f"{h:g} s")
            if n_steps is not None and n_steps % m:
                c.bad("run.stop_time", f"a whole number of {name}'s steps of {h:g} s (its "
                      "canHandleVariableCommunicationStepSize is false: no shorter last step)",
                      f"{n_steps * dt_ns * 1e-9:g} s")


def check_cycles(order: Sequence[str], ports: Mapping[str, Ports], wires: Sequence[Wire],
                 c: Checker) -> None:
    """Report each loop of direct feedthrough (module docstring), naming its signals."""
    edges: dict[str, list[str]] = {}
    for w in wires:
        edges.setdefault(w.source, []).append(w.target)
    for name in order:
        p = ports[name]
        for o in p.bus_outputs:
            for i in p.depends(o):
                edges.setdefault(f"{name}.{i}", []).append(f"{name}.{o}")
    for cycle in _cycles(edges):
        comps = list(dict.fromkeys(s.partition(".")[0] for s in cycle))
        c.bad("connections", "no loop of direct feedthrough under gauss-seidel (each output "
              "on it depends on the input before it in the same step, so no order of "
              f"{', '.join(comps)} breaks it: use a component without direct feedthrough in "
              "the loop, or run.algorithm = 'jacobi')", " -> ".join(cycle + [cycle[0]]))


def _cycles(edges: Mapping[str, Sequence[str]]) -> list[list[str]]:
    """One cycle through each strongly connected component that has one (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    sccs: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:  # iterative enough for our sizes: recursion depth = loop size
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            scc = []
            while True:
                w = stack.pop()
                on.discard(w)
                scc.append(w)
                if w == v:
                    break
            if len(scc) > 1 or v in edges.get(v, ()):
                sccs.append(scc)

    for v in list(edges):
        if v not in index:
            visit(v)
    out = []
    for scc in sccs:  # the shortest cycle through the smallest name, by breadth-first search
        members = set(scc)
        start = min(scc)
        parent: dict[str, str] = {}
        frontier = [start]
        found = start in edges.get(start, ())
        while frontier and not found:
            nxt = []
            for v in frontier:
                for w in edges.get(v, ()):
                    if w == start:
                        parent[start] = v
                        found = True
                        break
                    if w in members and w not in parent:
                        parent[w] = v
                        nxt.append(w)
                if found:
                    break
            frontier = nxt
        path = [start]
        v = parent.get(start, start)
        while v != start:
            path.append(v)
            v = parent[v]
        out.append([path[0]] + path[:0:-1])
    return out
