"""The numbers ``testbench review`` takes from a log (testbench/log/review.py): the
disturbances paired from ``/events``, each one's peak deviation, peak torque and recovery time
(the criteria's own recovery rule, :mod:`testbench.criteria`), the settle values, and the
equilibrium and band the run's metadata recorded."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from ..criteria import Recovery, evaluate
from .logread import ChannelData
from ..schedule import Disturbance
from .review_hil import ANGLES, torque_names
from .review_hil import num as _num


# ----------------------------------------------------------------------------- metrics
class _Rec:
    """The RecorderLike that :func:`testbench.criteria.evaluate` reads: the plant channel,
    or the samples ``window`` of it (views, no copies)."""

    def __init__(self, plant: ChannelData, window: slice = slice(None)):
        self.plant, self.window = plant, window
        self.t = plant.t_ns[window] * 1e-9

    def __getitem__(self, signal: str) -> np.ndarray:
        name = signal.partition(".")[2]
        x = self.plant.outputs.get(name, self.plant.inputs.get(name))
        return x[self.window]


def disturbances(events) -> list[dict[str, Any]]:
    """Pair ``disturbance_start`` / ``disturbance_end`` events by label, in start order."""
    out: list[dict[str, Any]] = []
    open_: dict[str, dict[str, Any]] = {}
    for e in events:
        label = str(e.data.get("label") or e.message.partition(":")[0] or e.source)
        if e.kind == "disturbance_start":
            d = {"label": label, "input": e.data.get("input"), "shape": e.data.get("shape"),
                 "amplitude": e.data.get("amplitude"), "start_ns": e.t_ns, "end_ns": None}
            open_[label] = d
            out.append(d)
        elif e.kind == "disturbance_end" and label in open_:
            open_.pop(label)["end_ns"] = e.t_ns
    seen: dict[str, int] = {}
    for d in out:  # criteria match disturbances by label: make repeated labels unique
        n = seen[d["label"]] = seen.get(d["label"], 0) + 1
        if n > 1:
            d["label"] = f"{d['label']}#{n}"
    return out


def _peak(t_ns: np.ndarray, x: np.ndarray) -> dict[str, float | None]:
    if x.size == 0 or np.all(np.isnan(x)):
        return {"value": None, "t_s": None}
    i = int(np.nanargmax(np.abs(x)))
    return {"value": _num(x[i]), "t_s": _num(t_ns[i] * 1e-9, 9)}


def disturbance_metrics(plant: ChannelData, dist: list[dict[str, Any]], eq: dict[str, float],
                        band_deg: float) -> list[dict[str, Any]]:
    t_ns = plant.t_ns
    tau = torque_names(plant)
    comp = plant.topic.lstrip("/")
    model = [Disturbance(str(d["input"]), "pulse", d["start_ns"] * 1e-9, d["label"],
                         duration=None if d["end_ns"] is None
                         else (d["end_ns"] - d["start_ns"]) * 1e-9) for d in dist]
    span = max((t_ns[-1] - t_ns[0]) * 1e-9, 1e-9)
    eq_sig = {f"{comp}.{a}": eq[a] for a in ANGLES}
    out = []
    starts = sorted(d["start_ns"] for d in dist)
    starts_of = [d["start_ns"] for d in dist]
    for d, m in zip(dist, model):
        later = [s for s in starts if s > d["start_ns"]]
        i0 = int(np.searchsorted(t_ns, d["start_ns"], "left"))
        i1 = int(np.searchsorted(t_ns, later[0], "left")) if later else len(t_ns)
        w = slice(i0, i1)
        r = None
        if d["end_ns"] is not None:
            # the recovery rule reads from the end to the next start (that sample included):
            # evaluate it on that window only, not on the whole log once per disturbance
            nxt = [s for o, s in zip(dist, starts_of) if o is not d and s >= d["end_ns"]]
            j1 = int(np.searchsorted(t_ns, min(nxt), "right")) if nxt else len(t_ns)
            crit = Recovery(m.label, m.label, tuple(eq_sig), band_deg, span)
            [r] = evaluate([crit], _Rec(plant, slice(i0, j1)), eq_sig, model, False)
        peaks = {a: _peak(t_ns[w], np.degrees(plant.outputs[a][w] - eq[a])) for a in ANGLES}
        torque = max((_peak(t_ns[w], plant.inputs[n][w]) | {"signal": n} for n in tau),
                     key=lambda p: abs(p["value"] or 0.0), default=None)
        recovery = None if r is None else _num(r.value, 9)
        out.append({
            "label": d["label"], "input": d["input"], "shape": d["shape"],
            "amplitude": d["amplitude"], "start_s": _num(d["start_ns"] * 1e-9, 9),
            "end_s": None if d["end_ns"] is None else _num(d["end_ns"] * 1e-9, 9),
            "window_end_s": _num(t_ns[i1 - 1] * 1e-9, 9) if i1 > i0 else None,
            "peak_deviation_deg": peaks, "band_deg": band_deg, "recovery_s": recovery,
            "recovered": recovery is not None,
            "recovery_note": None if r is None else r.message,
            "peak_torque_nm": torque,
        })
    return out


def settle(plant: ChannelData, window_s: float) -> dict[str, Any]:
    t_ns = plant.t_ns
    i0 = int(np.searchsorted(t_ns, t_ns[-1] - round(window_s * 1e9), "left"))
    vals = {a: _num(math.degrees(float(np.nanmean(plant.outputs[a][i0:]))))
            if np.isfinite(plant.outputs[a][i0:]).any() else None for a in ANGLES}
    return {"window_s": window_s, "from_s": _num(t_ns[i0] * 1e-9, 9),
            "to_s": _num(t_ns[-1] * 1e-9, 9), "deg": vals}


def _meta_json(meta: dict[str, str], key: str) -> Any:
    raw = meta.get(key)
    if raw is None:
        return None
    try:
        return json.loads(raw)
    except ValueError:
        return raw


def _band_from_scenario(run: dict[str, str]) -> float | None:
    for k, v in run.items():
        if k.startswith("resolved.criteria[") and k.endswith("].kind") and v == "recovery":
            try:
                return float(run[k[:-len("kind")] + "band_deg"])
            except (KeyError, ValueError):
                pass
    return None


def _equilibrium(run: dict[str, str], plant: ChannelData) -> tuple[dict[str, float], str]:
    try:
        eq = {"theta1": float(run["equilibrium.theta1o"]),
              "theta2": float(run["equilibrium.theta2o"])}
        if all(math.isfinite(v) for v in eq.values()):
            return eq, "run metadata"
    except (KeyError, ValueError):
        pass
    first = plant.t_ns[0]
    # no metadata (another writer, a hand-made log): the state before the first second
    i1 = max(1, int(np.searchsorted(plant.t_ns, first + 1_000_000_000)))
    return ({a: float(np.nanmedian(plant.outputs[a][:i1])) for a in ANGLES},
            "median of the first second (no equilibrium in the run metadata)")
