"""What a criterion is: the kinds' dataclasses, their result, and the span of a run each needs.

The kinds and their keys are described in :mod:`testbench.criteria`, which re-exports every
public name here; import from there. :func:`outside_run` names the criteria that a run
reaching a given stop time will not evaluate (the load-time warning).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Mapping, Protocol, Sequence, Union

import numpy as np

from .schedule import Disturbance

REST_WINDOW_S = 1.0  # recovery with band_around = "rest": the mean over this span before the start
BAND_AROUND = ("equilibrium", "rest")
KINDS = ("recovery", "max_deviation", "settle", "peak_torque", "no_fault")
KEYS: dict[str, tuple[str, ...]] = {
    "recovery": ("signals", "band_deg", "limit_s", "after", "or_next_disturbance", "band_around"),
    "max_deviation": ("signals", "window", "limit_deg"),
    "settle": ("signal", "target_deg", "tol_deg", "window_s", "target_nm", "tol_nm"),
    "peak_torque": ("signal", "limit_nm"),
    "no_fault": (),
}


@dataclass(frozen=True)
class Recovery:
    kind: ClassVar[str] = "recovery"
    name: str
    after: str  # the disturbance label
    signals: tuple[str, ...]
    band_deg: float
    limit_s: float
    or_next_disturbance: bool = False
    band_around: str = "equilibrium"  # or "rest" (module docstring)


@dataclass(frozen=True)
class MaxDeviation:
    kind: ClassVar[str] = "max_deviation"
    name: str
    signals: tuple[str, ...]
    limit_deg: float
    window: tuple[float, float] | None = None  # s; None: the whole recording


@dataclass(frozen=True)
class Settle:
    kind: ClassVar[str] = "settle"
    name: str
    signal: str
    tol_deg: float
    window_s: float
    target_deg: float | None = None  # None: the equilibrium; N·m when unit is "N.m"
    unit: str = "deg"  # "N.m": a torque (tol_nm, target_nm; tol_deg then holds N·m)


@dataclass(frozen=True)
class PeakTorque:
    kind: ClassVar[str] = "peak_torque"
    name: str
    limit_nm: float
    signal: str


@dataclass(frozen=True)
class NoFault:
    kind: ClassVar[str] = "no_fault"
    name: str = "no_fault"


Criterion = Union[Recovery, MaxDeviation, Settle, PeakTorque, NoFault]


@dataclass(frozen=True)
class CriterionResult:
    name: str
    passed: bool
    value: float | None  # inf / nan / None mean "no value" (e.g. never recovered)
    limit: float | None
    message: str
    # False: the run did not cover what the criterion judges (its window, a disturbance's
    # end): it has not passed, and the message says why it could not be judged
    evaluated: bool = True

    def to_json(self) -> dict[str, Any]:
        def num(x: float | None) -> float | None:
            return x if x is not None and math.isfinite(x) else None

        return {"name": self.name, "passed": self.passed, "value": num(self.value),
                "limit": num(self.limit), "evaluated": self.evaluated}


def not_evaluated(name: str, limit: float | None, why: str) -> CriterionResult:
    """A criterion the run could not judge (never a pass)."""
    return CriterionResult(name, False, None, limit, f"not evaluated: {why}", evaluated=False)


class RecorderLike(Protocol):
    @property
    def t(self) -> np.ndarray: ...  # sample times, s

    def __getitem__(self, signal: str) -> np.ndarray: ...


def _uncovered(cr: Criterion, t_ns: np.ndarray, by_label: Mapping[str, Disturbance]
               ) -> str | None:
    """Why the recording ``t_ns`` does not cover what ``cr`` judges; None when it does."""
    if isinstance(cr, NoFault):
        return None
    if t_ns.size == 0:
        return "no samples (the run stopped before its first step)"
    last_ns = int(t_ns[-1])
    last = f"the run ends at t={last_ns * 1e-9:g} s"
    if isinstance(cr, Recovery):
        d = by_label[cr.after]
        if d.end_ns is not None and d.end_ns >= last_ns:
            return (f"no samples after {d.label} ended at t={d.end_ns * 1e-9:g} s ({last}; "
                    "nothing to recover from)")
    elif isinstance(cr, MaxDeviation) and cr.window is not None:
        if round(cr.window[1] * 1e9) > last_ns:
            return (f"its window [{cr.window[0]:g}, {cr.window[1]:g}] s reaches past the run "
                    f"({last})")
    elif isinstance(cr, Settle):
        if round(cr.window_s * 1e9) > last_ns - int(t_ns[0]):
            return f"its {cr.window_s:g} s window is longer than the run ({last})"
    return None


def outside_run(criteria: Sequence[Criterion], disturbances: Sequence[Disturbance],
                stop_time: float) -> dict[str, str]:
    """name -> why, for each criterion that a run reaching ``stop_time`` will not evaluate
    (its recording spans t = 0 to stop_time)."""
    t_ns = np.array([0, round(stop_time * 1e9)], dtype=np.int64)
    by_label = {d.label: d for d in disturbances}
    found = {}
    for cr in criteria:
        why = _uncovered(cr, t_ns, by_label)
        if why is not None:
            found[cr.name] = why
    return found

