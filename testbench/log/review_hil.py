"""Sim versus HIL for ``testbench review``: two runs compared on scenario time, and the
real-time statistics of a HIL run.

``compare`` interpolates the second run at the first one's samples inside their overlap (no
interpolation when the grids are the same) and reports the RMS and largest difference of
θ1, θ2 (degrees) and the torque (N·m). Alignment is on scenario time, as logged: a HIL log's
row k+1 is the pose measured about t_k (one step of latency), which shows up as a difference
here, as it does in the paper's Fig. 5. ``stalls`` lists the runs of lost steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .logread import ChannelData
from .review_read import ReadLog

ANGLES = ("theta1", "theta2")
TORQUES = ("tau_knee", "tau", "u1", "u2")  # plant inputs taken as the applied torque
CLOCK = ("lateness_us", "compute_us", "overruns")  # testbench.realtime.ClockStats, per step
# (and ``skipped``, the slots skipped before the step, in logs of the ``skip`` policy)


def num(x: float | None, digits: int | None = None) -> float | None:
    """JSON-ready: None for missing or non-finite; times are rounded to the ns (9)."""
    if x is None or not math.isfinite(x):
        return None
    return float(x) if digits is None else round(float(x), digits)


def is_hil(report: dict[str, Any]) -> bool:
    """Whether a review report is of a run on hardware (a serial: plant, real time)."""
    return report.get("realtime") is not None or str(report.get("plant") or "").startswith(
        "serial:")


def torque_names(plant: ChannelData) -> list[str]:
    return [t for t in TORQUES if t in plant.inputs]


def compare(a: ChannelData, b: ChannelData) -> dict[str, Any]:
    """b against a on scenario time: b interpolated at a's samples inside the overlap."""
    t0, t1 = max(a.t_ns[0], b.t_ns[0]), min(a.t_ns[-1], b.t_ns[-1])
    if t1 <= t0:
        return {"overlap_s": None, "signals": {}}
    i0, i1 = np.searchsorted(a.t_ns, t0, "left"), np.searchsorted(a.t_ns, t1, "right")
    ta = a.t_ns[i0:i1]
    with np.errstate(over="ignore"):  # a huge angle (a diverged run) becomes inf, not noise
        pairs = [(f"{n}_deg", np.degrees(a.outputs[n]), np.degrees(b.outputs[n]))
                 for n in ANGLES]
    for n in torque_names(a):
        if n in b.inputs:
            pairs.append((f"{n}_nm", a.inputs[n], b.inputs[n]))
    same_grid = len(ta) == len(b.t_ns) and np.array_equal(ta, b.t_ns)
    out = {}
    for name, xa, xb in pairs:
        yb = xb if same_grid else np.interp(ta, b.t_ns, xb)
        with np.errstate(invalid="ignore", over="ignore"):
            diff = xa[i0:i1] - yb
        ok = np.isfinite(diff)
        if not ok.any():
            out[name] = {"rms": None, "max": None, "t_max_s": None}
            continue
        j = int(np.argmax(np.where(ok, np.abs(diff), -1.0)))
        out[name] = {"rms": num(float(np.sqrt(np.mean(diff[ok] ** 2)))),
                     "max": num(float(abs(diff[j]))), "t_max_s": num(ta[j] * 1e-9, 9)}
    return {"overlap_s": [num(t0 * 1e-9, 9), num(t1 * 1e-9, 9)], "samples": int(len(ta)),
            "interpolated": not same_grid, "signals": out}


def _pct(x: np.ndarray) -> dict[str, float | None]:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": round(float(np.percentile(x, 50)), 1),
            "p99": round(float(np.percentile(x, 99)), 1), "max": round(float(x.max()), 1)}


def clock_stats(clock: ChannelData, dt_ns: int | None) -> dict[str, Any]:
    """The CLI.md ``realtime`` object from the per-step clock channel, computed as
    testbench.realtime.RealtimeClock.stats does (lateness: how late each step started; lost
    steps: those a whole period late; compute time; overruns).

    The clock component is stepped inside step j, so the log row after step j holds the
    lateness of step j and the compute time of the step before it: rows 2.. are the steps
    run after step 0 (row 0 is the start, row 1 the first step's zeros; ``steps`` counts
    them). The last step's figures never reach the log, nor do slots the ``skip`` policy
    skipped after the last step that ran (no row follows them), so these can differ from
    the run's own by that one step and those slots. Slots the ``skip`` policy skipped have
    no row: the next row's ``skipped`` counts them, and they are lost steps."""
    late = clock.outputs["lateness_us"][2:]
    over = clock.outputs["overruns"]
    skipped = _skipped(clock)[2:]
    out: dict[str, Any] = {"lateness_us": _pct(late),
                           "overruns": int(np.nanmax(over)) if np.isfinite(over).any() else None,
                           "lost_steps": None, "compute_us": _pct(clock.outputs["compute_us"][2:]),
                           "steps": int(late.size), "skipped_steps": int(skipped.sum()),
                           "source": "the /clock channel"}
    if dt_ns:
        out["lost_steps"] = int(np.count_nonzero(late >= dt_ns / 1e3)) + int(skipped.sum())
        out["period_us"] = dt_ns / 1e3
    return out


def _skipped(clock: ChannelData) -> np.ndarray:
    """Per row, the slots skipped right before its step (zeros for a log without them)."""
    x = clock.outputs.get("skipped")
    if x is None:
        return np.zeros(len(clock.t_ns), dtype=np.int64)
    return np.nan_to_num(np.asarray(x, float)).astype(np.int64)


@dataclass(frozen=True)
class Stall:
    """A run of consecutive lost steps in a HIL log: the run loop (or its board) was held up
    for about ``late_ms`` from about ``at_s``. Deadlines are absolute, so with the ``burst``
    policy the steps after the hold-up start late until the loop has caught up (``steps`` is
    a little more than ``late_ms`` periods); with ``skip`` they are the slots skipped
    (``steps`` is about ``late_ms`` periods)."""

    at_s: float  # scenario time of the first lost step (its deadline)
    steps: int
    late_ms: float  # how late that first step started


def stalls(clock: ChannelData, dt_ns: int) -> list[Stall]:
    """The runs of lost steps (a whole period late or more, or skipped) in the /clock
    channel, in time order; same rows as :func:`clock_stats`, so their steps add up to its
    ``lost_steps``. A row's step began at its time less one period; the slots skipped
    before it, just before that."""
    late = clock.outputs["lateness_us"][2:]
    skipped = _skipped(clock)[2:]
    start_ns = clock.t_ns[2:] - dt_ns  # each row's step's slot
    n_lost = (late >= dt_ns / 1e3).astype(np.int64) + skipped
    edges = np.flatnonzero(np.diff(np.r_[0, (n_lost > 0).astype(np.int8), 0]))
    out = []
    for a, b in zip(edges[::2], edges[1::2]):
        first_ns = int(start_ns[a]) - int(skipped[a]) * dt_ns  # the first lost slot
        # how late that slot's step would have started: the rows' step started at
        # its slot + its lateness
        late_ms = (start_ns[a] + late[a] * 1e3 - first_ns) / 1e6
        out.append(Stall(first_ns * 1e-9, int(n_lost[a:b].sum()), float(late_ms)))
    return out


def realtime_stats(log: ReadLog, run: dict[str, str], result: Any) -> dict[str, Any] | None:
    """The review's ``realtime`` object: the logged run result's (or run_end event's) when
    there is one, else recomputed from the /clock channel (a killed or recovered run); None
    for a run that was not real time. Always ``source`` and ``steps``; ``overrun_events``."""
    hil = run.get("realtime") == "true" or str(run.get("plant", "")).startswith("serial:")
    stats = result.get("realtime") if isinstance(result, dict) else None
    for e in reversed(log.data.events):
        if stats is None and e.kind == "run_end":
            stats = e.data.get("realtime")
    clock = next((c for c in log.data.channels.values() if all(k in c.outputs for k in CLOCK)),
                 None)
    overruns = [e for e in log.data.events if e.kind == "overrun"]
    if not hil and not stats and clock is None and not overruns:
        return None
    if isinstance(stats, dict) and stats:
        # the run's own figures, exact (the /clock channel misses the last step); ``steps``
        # kept as with the channel: the steps they cover, the run's count (the channel's
        # when the result has none, or None)
        out = dict(stats, source="the run result")
        steps = result.get("steps") if isinstance(result, dict) else None
        if not isinstance(steps, int) and clock is not None and len(clock.t_ns) > 1:
            steps = int(len(clock.t_ns) - 1)  # row 0 is the start
        out.setdefault("steps", steps if isinstance(steps, int) else None)
    elif clock is not None and len(clock.t_ns) > 1:
        try:
            dt_ns = int(run.get("step_ns") or run.get("dt_ns") or 0)
        except ValueError:
            dt_ns = 0
        out = clock_stats(clock, dt_ns)
    else:
        out = {"note": "the log carries no real-time statistics"}
    out["overrun_events"] = len(overruns)
    return out
