"""Real-time criteria of a HIL run: lost steps, lateness and overruns judged against limits.

A HIL run is judged by its scenario's criteria *and* by what its clock held. The limits come
from the HIL file (``[realtime.strict]`` for a real-time host, ``[realtime.shared]`` for one
that is not; hil/leg.toml, testbench/realtime_host.py picks one before the run):

* ``max_lost_steps`` — at most this many slots whose step did not run on time (skipped, or
  started a whole period late: ``realtime.lost_steps``). The shipped value is 0 on either
  host: a run that loses steps is not a pass unless the HIL file says it may.
* ``max_lateness_us`` — no executed step started later than this after its deadline
  (``realtime.lateness_us.max``).
* ``max_overruns`` — at most this many steps finished after the next deadline
  (``realtime.overruns``); absent: not judged.

The same table holds the safe stops the clock applies *during* the run (exit 3, before any
criterion): ``overrun_limit`` consecutive overruns, ``skip_limit`` consecutive skipped
periods; and may set the host's link watchdog (``host_watchdog_ms``, exit 4): on a host whose
own stalls outlast ``link.host_watchdog_ms`` a sound link would be reported lost.

Usage: ``results = evaluate_realtime(limits, clock.figures(), source)``, one
:class:`~testbench.criteria.CriterionResult` per limit that is set, appended to the
scenario's (rigs/leg/assemble.py does this for every run on a ``serial:`` plant).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from .criteria import CriterionResult

CRITERIA = ("max_lost_steps", "max_lateness_us", "max_overruns")
STOPS = ("overrun_limit", "skip_limit")


@dataclass(frozen=True)
class RealtimeLimits:
    """One host profile of the HIL file: the run's safe stops and its real-time criteria
    (None: not judged / no stop)."""

    overrun_limit: int = 10
    skip_limit: int | None = 20
    max_lost_steps: int | None = 0
    max_lateness_us: float | None = 500.0
    max_overruns: int | None = 0
    host_watchdog_ms: float | None = None  # None: the HIL file's link.host_watchdog_ms

    def to_json(self) -> dict:
        return asdict(self)


def evaluate_realtime(limits: RealtimeLimits, figures: dict, source: str = "the HIL file"
                      ) -> list[CriterionResult]:
    """Results for the limits that are set, from the clock's figures (the ``realtime``
    object: ``lost_steps``, ``skipped_steps``, ``lateness_us``, ``overruns``, ``steps``)."""
    out = []
    where = f"{source}, {figures.get('profile', 'realtime')} limits"
    steps = figures.get("steps")
    of = f" of {steps}" if steps is not None else ""
    if limits.max_lost_steps is not None:
        lost, skipped = int(figures["lost_steps"]), int(figures.get("skipped_steps", 0))
        ok = lost <= limits.max_lost_steps
        how = (f" ({skipped} skipped, {lost - skipped} started a whole period late)"
               if lost else "")
        out.append(CriterionResult(
            "max_lost_steps", ok, float(lost), float(limits.max_lost_steps),
            f"lost {lost} steps{of}{how} ({'within' if ok else 'more than'} "
            f"max_lost_steps = {limits.max_lost_steps}, {where})"))
    if limits.max_lateness_us is not None:
        late = float(figures["lateness_us"]["max"])
        ok = late <= limits.max_lateness_us
        out.append(CriterionResult(
            "max_lateness_us", ok, late, float(limits.max_lateness_us),
            f"latest step start {late:.0f} µs after its deadline (p99 "
            f"{figures['lateness_us']['p99']:.0f} µs; {'within' if ok else 'more than'} "
            f"max_lateness_us = {limits.max_lateness_us:g}, {where})"))
    if limits.max_overruns is not None:
        n = int(figures["overruns"])
        ok = n <= limits.max_overruns
        out.append(CriterionResult(
            "max_overruns", ok, float(n), float(limits.max_overruns),
            f"{n} steps finished after the next deadline ({'within' if ok else 'more than'} "
            f"max_overruns = {limits.max_overruns}, {where})"))
    return out
