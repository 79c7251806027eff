"""``testbench review RUN.mcap``: what a run log says, after the session.

For a leg log: scenario, plant, duration, outcome, faults; for each disturbance in
``/events`` the peak deviation of θ1 and θ2 from the equilibrium, the recovery time to a band
(the scenario's recovery band, else 0.1°; ``--band-deg``), the peak knee torque; the settle
values (mean of the last ``--settle-s`` seconds; the paper reports θ1 89.78°, θ2 −3.15°);
real-time statistics for HIL runs. ``--against OTHER.mcap`` compares two runs on scenario
time (RMS and max difference per signal), ``--plot PNG`` draws them
(:mod:`testbench.log.review_plot`). Biped logs get the step analysis of
:mod:`rigs.biped.review` (a rig's review extension: :func:`extensions`).

Definitions (the same as :mod:`testbench.criteria`, whose recovery rule is reused):

* a disturbance's window runs from its start to the next disturbance's start (or the log's
  end); peak deviation and peak torque are taken over that window;
* recovery time: from the disturbance's end until both angles are back inside the band and
  stay there for the rest of the window; ``null`` when they never are.

Exit 0 when the log was reviewed (whatever the run's outcome, which is in the output);
2 on bad input. A truncated log is reviewed as far as it can be read, with a warning.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import EXIT_PASSED, InputError
from .logread import ChannelData
from .mcap_losses import describe
from .review_hil import (ANGLES, CLOCK, TORQUES, compare, is_hil, realtime_stats,
                         torque_names)
from .review_hil import num as _num
from .review_metrics import (_band_from_scenario, _equilibrium, _meta_json, _peak,  # noqa: F401
                             _Rec, disturbance_metrics, disturbances, settle)
from .review_read import ReadLog, read

_log = logging.getLogger(__name__)

DEFAULT_BAND_DEG = 0.1
DEFAULT_SETTLE_S = 2.0


# ----------------------------------------------------------------------------- loading
def is_plant(channel, schema: dict[str, Any] | None) -> set[str] | bool:
    """The channel that carries the robot's angles and the torque applied to it: the FMU
    plant, or a HIL device (the encoder channel has the angles but no torque input).
    Returns the fields review uses (only those are parsed), or False."""
    try:
        outputs = schema["properties"]["outputs"]["properties"]
        inputs = schema["properties"]["inputs"]["properties"]
    except (KeyError, TypeError):
        return False
    if all(c in outputs for c in CLOCK):  # the real-time clock of a HIL run
        return set(CLOCK)
    if not (all(a in outputs for a in ANGLES) and any(t in inputs for t in TORQUES)):
        return False
    wanted = {*ANGLES, *TORQUES}
    for _, ext in extensions():
        wanted |= set(ext.fields(outputs))
    return wanted


def extensions() -> list[tuple[str, Any]]:
    """The rigs' review extensions (``Rig.review``: a module with ``fields(outputs)``, the
    plant fields it reads, and ``analyze(plant)``, its part of the report or None; optional:
    ``table(part)``, a rich Table for the text review, ``figure(plt, report, plant)``, its
    ``--plot`` instead of the angles' figure, ``SETTLES = False``, no settle row), by rig."""
    from ..rig import load, registered

    return [(name, load(rig.review)) for name, rig in sorted(registered().items())
            if rig.review]


def load(path: str | Path, signals: list | None = None,
         need_plant: bool = True) -> tuple[ReadLog, ChannelData | None]:
    """Read the plant channel (and the ``signals``, see :mod:`testbench.log.review_signals`) and
    the events of ``path`` (bad input: InputError). Without ``need_plant`` the plant is
    None when the log has none, or none with a readable sample (a run that faulted at
    step 0, a log of another system)."""
    from . import review_signals

    want = review_signals.fields(signals or [])

    def select(channel, schema):
        got = is_plant(channel, schema)
        extra = want.get(channel.topic)
        if not extra:
            return got
        return extra | (got if isinstance(got, set) else set())

    log = read(path, select)
    if signals:
        review_signals.check(log, signals)
    plants = {n: c for n, c in log.data.channels.items()
              if all(a in c.outputs for a in ANGLES)}
    if not plants:
        if not need_plant:
            return log, None
        topics = ", ".join(sorted(c.topic for c in log.channels.values()))
        raise InputError(f"{path}: no plant channel (a component with outputs theta1 and "
                         f"theta2 and a torque input {'/'.join(TORQUES)}); topics: {topics}")
    name = "plant" if "plant" in plants else sorted(plants)[0]
    plant = plants[name]
    if len(plant.t_ns) == 0:
        if not need_plant:
            return log, None
        raise InputError(f"{path}: the plant channel /{name} holds no readable message"
                         + (f" ({log.data.error})" if log.data.error else ""))
    return log, plant


def _is_encoder(channel, schema: dict[str, Any] | None) -> set[str] | bool:
    """A simulation's encoder channel: the angles the controller read (quantised)."""
    try:
        outputs = schema["properties"]["outputs"]["properties"]
    except (KeyError, TypeError):
        return False
    return set(ANGLES) if (getattr(channel, "topic", "") == "/encoder"
                           and all(a in outputs for a in ANGLES)) else False


def as_measured(path: str | Path, plant: ChannelData) -> ChannelData | None:
    """``plant`` with θ1, θ2 replaced by the log's encoder readings (each held until the next
    one, NaN before the first), or None when the log has no encoder channel: a simulation's
    angles as a HIL run sees its own, so that sim and HIL compare like with like."""
    enc = read(path, _is_encoder).data.channels.get("encoder")
    if enc is None or len(enc.t_ns) == 0:
        return None
    idx = np.searchsorted(enc.t_ns, plant.t_ns, "right") - 1
    held = {a: np.where(idx >= 0, enc.outputs[a][np.maximum(idx, 0)], np.nan) for a in ANGLES}
    return ChannelData(plant.topic, plant.t_ns, plant.inputs, {**plant.outputs, **held})


def like_with_like(mine: tuple[str, ChannelData, bool], theirs: tuple[str, ChannelData, bool]
                   ) -> tuple[ChannelData, ChannelData, str]:
    """The two channels to compare and what their angles are. Each of ``mine`` and
    ``theirs`` is (log path, plant channel, is HIL). A HIL plant's angles are its encoder
    readings and a simulation's plant holds the true angles: sim against HIL compares the
    sim's encoder with the HIL encoder; two simulations compare true angles; two HIL runs
    their encoders."""
    (pa, a, ha), (pb, b, hb) = mine, theirs
    if ha == hb:
        return a, b, "encoder readings (both HIL)" if ha else "true angles (both simulated)"
    sim_path, sim = (pb, b) if ha else (pa, a)
    m = as_measured(sim_path, sim)
    if m is None:
        return a, b, "HIL encoder against simulated true angles (the simulation logged no encoder)"
    return (a, m, "encoder readings (sim quantised by its encoder, HIL as read)") if ha else \
        (m, b, "encoder readings (sim quantised by its encoder, HIL as read)")


def summarize(log: ReadLog, plant: ChannelData, band_deg: float | None = None,
              settle_s: float = DEFAULT_SETTLE_S) -> dict[str, Any]:
    """Everything ``review --json`` prints for one log."""
    # a diverged run logs huge angles: they become inf in degrees, which is the truth
    with np.errstate(over="ignore", invalid="ignore"):
        return _summarize(log, plant, band_deg, settle_s)


def _summarize(log: ReadLog, plant: ChannelData | None, band_deg: float | None,
               settle_s: float) -> dict[str, Any]:
    md = log.data.metadata
    run = md.get("run", {})
    result = {k: _meta_json(md["result"], k) for k in md["result"]} if "result" in md else None
    if result is None:  # a killed run has no result metadata; the run_end event may remain
        ends = [e for e in log.data.events if e.kind == "run_end"]
        result = dict(ends[-1].data) if ends else None
    band = band_deg if band_deg is not None else (_band_from_scenario(run) or DEFAULT_BAND_DEG)
    dist = disturbances(log.data.events)
    faults = [{"t_s": _num(e.t_ns * 1e-9, 9), "kind": e.data.get("kind", e.kind),
               "component": e.data.get("component", e.source), "message": e.message}
              for e in log.data.events if e.kind == "fault"]
    warnings = []
    if not log.data.complete:
        warnings.append(f"the log is truncated ({log.data.error}); reviewed the "
                        f"{log.data.message_count} messages up to t={log.last_ns * 1e-9:.3f} s "
                        f"that could be read; `testbench recover` rewrites it as a valid file")
    for gap in log.damaged:
        warnings.append(f"the log is damaged: {describe(gap)}; reviewed the rest")
    if log.orphans:
        warnings.append(f"{log.orphans} messages on channels no surviving record defines "
                        f"were skipped")
    for topic, why in sorted(log.schema_lost.items()):
        warnings.append(f"{topic}: {why}; its messages were decoded without it (field names "
                        f"from the messages, no units)")
    if result is None:
        warnings.append("no run result in the log (the run did not finish writing it)")
    for topic in log.unordered:
        warnings.append(f"{topic}: message log times decrease somewhere (sorted for review)")
    counts = {c.topic: log.counts.get(cid, 0) for cid, c in sorted(log.channels.items())}
    report: dict[str, Any] = {
        "log": str(log.path), "complete": log.data.complete, "warnings": warnings,
        "damaged": log.damaged, "schema_lost": dict(log.schema_lost),
        "library": log.library, "scenario": run.get("scenario"),
        "scenario_name": run.get("scenario.name"), "plant": run.get("plant"),
        "controller": run.get("controller"), "git_revision": run.get("git_revision"),
        "plant_channel": None if plant is None else plant.topic,
        "duration_s": None, "samples": 0,
        "outcome": result.get("outcome") if result else "unknown",
        "exit_code": result.get("exit_code") if result else None,
        "faults": faults,
        "criteria": (result or {}).get("criteria") or [],
        "equilibrium_deg": None, "equilibrium_source": None,
        "band_deg": band, "disturbances": [], "settle": None,
        "realtime": realtime_stats(log, run, result),
        "channels": counts,
        "run_metadata": dict(run),
    }
    if plant is None:
        if not any(log.data.channels[n].t_ns.size for n in log.data.channels):
            warnings.append("no component sample in the log (the run stopped before its "
                            "first step"
                            + (f": {faults[0]['message']})" if faults else ")"))
        return report
    eq, eq_source = _equilibrium(run, plant)
    t = plant.t_ns
    report.update({
        "duration_s": _num((t[-1] - t[0]) * 1e-9, 9), "samples": int(len(t)),
        "equilibrium_deg": {a: _num(math.degrees(v)) for a, v in eq.items()},
        "equilibrium_source": eq_source,
        "disturbances": disturbance_metrics(plant, dist, eq, band),
        "settle": settle(plant, settle_s),
    })
    return report


# ----------------------------------------------------------------------------- CLI
def add_parser(subparsers) -> None:
    """Register ``review`` and ``recover`` on the CLI's subparsers."""
    p = subparsers.add_parser(
        "review", help="summarise a run log: disturbances, recovery, settle, sim vs HIL",
        description="Summarise a run log: scenario, plant, duration, outcome, faults; for each "
                    "disturbance in /events the peak deviation of θ1 and θ2 from equilibrium, "
                    "the recovery time to a band and the peak torque; the settle values; "
                    "real-time statistics of HIL runs; for a biped log the steps, step "
                    "periods and ω1⁻ at each impact (the Poincaré sequence) and whether it "
                    "converges. Exit 0 when the log was reviewed (the run's own outcome is in "
                    "the output), 2 on bad input; a truncated log is reviewed as far as it "
                    "can be read, with a warning.")
    p.add_argument("log", metavar="RUN.mcap", help="the run log (MCAP) to review")
    p.add_argument("--against", metavar="OTHER.mcap",
                   help="a second run to compare with, aligned on scenario time")
    p.add_argument("--plot", metavar="PNG", help="write θ1, θ2 and the torque against time "
                   "(with --signals: those signals, one panel per unit)")
    p.add_argument("--signals", metavar="A.X,B.Y",
                   help="signals to report, plot (with --plot, units from the log) or write "
                        "(--csv), as COMPONENT.VARIABLE; works on any testbench log")
    p.add_argument("--csv", metavar="OUT.csv",
                   help="write the --signals as CSV: t_s, then one column per signal")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--band-deg", type=float, metavar="DEG",
                   help="recovery band (default: the scenario's, else 0.1°)")
    p.add_argument("--settle-s", type=float, default=DEFAULT_SETTLE_S, metavar="S",
                   help=f"settle values: mean over the last S seconds (default {DEFAULT_SETTLE_S:g})")
    p.set_defaults(func=run_review)
    from . import recover

    recover.add_parser(subparsers)


def run_review(args: argparse.Namespace) -> int:
    from . import review_signals

    for flag, v in (("--band-deg", args.band_deg), ("--settle-s", args.settle_s)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise InputError(f"{flag}: expected a number > 0, got {v:g}")
    signals = review_signals.parse(args.signals) if args.signals is not None else None
    if args.csv and not signals:
        raise InputError("--csv: name the signals to write with --signals a.x,b.y")
    log, plant = load(args.log, signals, need_plant=False)
    report = summarize(log, plant, args.band_deg, args.settle_s)
    if signals:
        report["signals"] = review_signals.stats(log, signals)
    other = None
    if args.against:
        if plant is None:
            raise InputError(f"--against: {args.log} has no plant sample to compare")
        olog, other = load(args.against)
        theirs = summarize(olog, other, report["band_deg"], args.settle_s)
        plant, other, angles = like_with_like((args.log, plant, is_hil(report)),
                                              (args.against, other, is_hil(theirs)))
        report["against"] = {"log": str(olog.path), "complete": olog.data.complete,
                             "scenario_name": theirs["scenario_name"],
                             "plant": theirs["plant"], "realtime": theirs["realtime"],
                             "outcome": theirs["outcome"], "angles": angles,
                             **compare(plant, other)}
        if not olog.data.complete:
            report["warnings"].append(f"{args.against}: truncated ({olog.data.error})")
    for name, ext in extensions():  # e.g. "biped": its impacts and their convergence
        part = ext.analyze(plant) if plant is not None else None
        if part is not None:
            report[name] = part
    if args.csv:
        rows = review_signals.write_csv(args.csv, log, signals)
        report["csv"] = {"path": str(args.csv), "rows": rows}
    if args.plot:
        if signals:
            report["plot"] = review_signals.plot(args.plot, log, signals)
        elif plant is None:
            report["warnings"].append(f"--plot: no plant sample to draw; {args.plot} not "
                                      f"written (name signals with --signals)")
        else:
            from . import review_plot

            report["plot"] = review_plot.plot(args.plot, report, plant, log, other,
                                              args.against)
    for w in report["warnings"]:
        _log.warning("%s", w)
    if args.json:
        sys.stdout.write(json.dumps(report, allow_nan=False) + "\n")
    else:
        from .review_table import render

        render(report)
    return EXIT_PASSED


__all__ = ["add_parser", "compare", "load", "summarize", "torque_names"]
