"""``testbench review RUN.mcap --signals a.x,b.y [--plot P.png] [--csv OUT.csv]`` on any log.

A signal is ``COMPONENT.VARIABLE``: an output of the component's channel ``/COMPONENT``, or
its input when it has no output of that name (as :class:`testbench.log.logread.LogData` reads
it). Only the channels and fields named are parsed (:func:`select` for
:func:`testbench.log.review_read.read`). Units come from the channel's JSON schema when it states
them (``"unit"`` on the field's property, as the logger writes them from the FMU).

* :func:`stats`: per signal its unit, sample count, first and last time, min, max, final;
* :func:`write_csv`: time in seconds (``t_s``, nanosecond digits) and one column per signal,
  on the union of the channels' sample times: a cell is empty where that channel has no
  sample at that time, ``nan`` where the log holds null (a NaN or inf);
* :func:`plot`: the signals against time, one panel per unit (a signal without a unit
  gets a panel of its own).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..figures import save_figure
from .review_read import ReadLog, component_schema

Signal = tuple[str, str]  # (component, variable)


def parse(text: str) -> list[Signal]:
    """``"a.x,b.y"`` -> [("a", "x"), ("b", "y")]; bad input names the flag."""
    out: list[Signal] = []
    bad = []
    for item in (s.strip() for s in text.split(",")):
        comp, dot, name = item.partition(".")
        if not (comp and dot and name):
            bad.append(item or "(empty)")
        elif (comp, name) not in out:
            out.append((comp, name))
    if bad or not out:
        raise InputError(f"--signals: expected COMPONENT.VARIABLE[,COMPONENT.VARIABLE...], "
                         f"got {', '.join(repr(b) for b in bad) or repr(text)}")
    return out


def fields(signals: list[Signal]) -> dict[str, set[str]]:
    """topic -> the field names to parse."""
    out: dict[str, set[str]] = {}
    for comp, name in signals:
        out.setdefault(f"/{comp}", set()).add(name)
    return out


def _props(schema: dict[str, Any] | None, part: str) -> dict[str, Any]:
    try:
        return dict(schema["properties"][part]["properties"])
    except (KeyError, TypeError):
        return {}


def check(log: ReadLog, signals: list[Signal]) -> None:
    """Every signal names a component channel of the log and one of its fields; all the
    problems at once, with the candidates."""
    by_topic = {c.topic: c for c in log.channels.values()}
    problems = []
    for comp, name in signals:
        ch = by_topic.get(f"/{comp}")
        schema = component_schema(log.schemas.get(ch.schema_id)) if ch else None
        if schema is None:
            comps = sorted(t.lstrip("/") for t, c in by_topic.items()
                           if component_schema(log.schemas.get(c.schema_id)))
            problems.append(f"--signals: {comp}.{name}: no component {comp!r} in "
                            f"{log.path}; components: {', '.join(comps) or 'none'}")
            continue
        ins, outs = _props(schema, "inputs"), _props(schema, "outputs")
        if name not in ins and name not in outs:
            problems.append(f"--signals: {comp}.{name}: {comp} has no variable {name!r}; "
                            f"outputs: {', '.join(outs) or 'none'}; inputs: "
                            f"{', '.join(ins) or 'none'}")
    if problems:
        raise InputError(problems)


def unit(log: ReadLog, signal: Signal) -> str | None:
    """The signal's unit from its channel's schema, or None when the schema states none."""
    comp, name = signal
    for ch in log.channels.values():
        if ch.topic == f"/{comp}":
            schema = component_schema(log.schemas.get(ch.schema_id))
            outs, ins = _props(schema, "outputs"), _props(schema, "inputs")
            prop = outs.get(name, ins.get(name))
            if isinstance(prop, dict) and isinstance(prop.get("unit"), str) and prop["unit"]:
                return prop["unit"]
    return None


def series(log: ReadLog, signal: Signal) -> tuple[np.ndarray, np.ndarray]:
    """(t_ns, values) of one signal (empty when its channel holds no readable message)."""
    comp, name = signal
    ch = log.data.channels.get(comp)
    if ch is None:
        return np.zeros(0, np.int64), np.zeros(0)
    x = ch.outputs.get(name, ch.inputs.get(name))
    return (ch.t_ns, x) if x is not None else (np.zeros(0, np.int64), np.zeros(0))


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def stats(log: ReadLog, signals: list[Signal]) -> dict[str, dict[str, Any]]:
    out = {}
    for sig in signals:
        t, x = series(log, sig)
        finite = x[np.isfinite(x)]
        out[".".join(sig)] = {
            "unit": unit(log, sig), "samples": int(len(t)),
            "from_s": float(t[0]) * 1e-9 if len(t) else None,
            "to_s": float(t[-1]) * 1e-9 if len(t) else None,
            "min": _num(finite.min()) if finite.size else None,
            "max": _num(finite.max()) if finite.size else None,
            "final": _num(x[-1]) if len(x) else None,
            "non_finite": int(len(x) - finite.size)}
    return out


def write_csv(path: str | Path, log: ReadLog, signals: list[Signal]) -> int:
    """Write the CSV; returns the number of rows. OSError becomes bad input (--csv)."""
    data = [series(log, s) for s in signals]
    times = np.unique(np.concatenate([t for t, _ in data])) if data else np.zeros(0, np.int64)
    cols = []
    for t, x in data:
        col = np.full(len(times), "", dtype=object)
        at = np.searchsorted(times, t)
        col[at] = ["%.17g" % v if math.isfinite(v) else "nan" for v in x.tolist()]
        cols.append(col)
    try:
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["t_s", *(".".join(s) for s in signals)])
            for i, t_ns in enumerate(times.tolist()):
                w.writerow([f"{t_ns // 1_000_000_000}.{t_ns % 1_000_000_000:09d}",
                            *(c[i] for c in cols)])
    except BrokenPipeError:  # --csv /dev/stdout | head: the reader is done (cli.main)
        raise
    except OSError as e:
        raise InputError(f"--csv: cannot write {path}: {e.strerror or e}") from None
    return len(times)


def plot(path: str | Path, log: ReadLog, signals: list[Signal]) -> dict[str, Any]:
    """The signals against time, one panel per unit; returns {"path", "panels"}."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels: dict[Any, list[Signal]] = {}  # by unit; a signal without one gets its own
    for s in signals:
        u = unit(log, s)
        panels.setdefault(u if u else ("", s), []).append(s)
    fig, axes = plt.subplots(len(panels), 1, sharex=True, squeeze=False,
                             figsize=(10, 2.6 * len(panels) + 0.8))
    for ax, (u, sigs) in zip(axes[:, 0], panels.items()):
        for s in sigs:
            t, x = series(log, s)
            ax.plot(t * 1e-9, x, label=".".join(s), lw=1)
        ax.set_ylabel(u if isinstance(u, str) else f"{'.'.join(u[1])} (no unit in the log)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)  # off the traces
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(str(log.path), fontsize=9)
    fig.tight_layout()
    save_figure(plt, fig, path, "--plot", 110)
    return {"path": str(path),
            "panels": [{"unit": u if isinstance(u, str) else None,
                        "signals": [".".join(s) for s in v]} for u, v in panels.items()]}
