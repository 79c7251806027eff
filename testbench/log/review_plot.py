"""``review --plot PNG``: θ1 and θ2 in degrees and the knee torque against time, with the
disturbance windows shaded; with ``--against`` the second run overlaid (paper Fig. 5:
simulated dashed, actual solid). A log with a rig's part in its report (``review`` extension,
``Rig.review``) gets that rig's ``figure(plt, report, plant)`` instead (the biped's:
rigs/biped/review_figure.py), drawn with :func:`envelope` and :func:`legend_above`.

Long logs are drawn through a min/max envelope per horizontal bin, so an hour at 1 kHz
plots in about a second and keeps every peak.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from .logread import ChannelData

_BINS = 3000  # envelope bins: more than the pixels across a 12-inch figure at 150 dpi


def _envelope(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """At most 2*_BINS points with each bin's minimum and maximum, in time order."""
    n = len(t)
    if n <= 4 * _BINS:
        return t, x
    k = n // _BINS
    m = k * _BINS
    tb, xb = t[:m].reshape(_BINS, k), x[:m].reshape(_BINS, k)
    finite = np.where(np.isfinite(xb), xb, np.nan)
    with np.errstate(all="ignore"):
        lo, hi = np.nanmin(finite, axis=1), np.nanmax(finite, axis=1)
    tt = np.repeat(tb[:, 0], 2)
    xx = np.column_stack([lo, hi]).ravel()
    return np.concatenate([tt, t[m:]]), np.concatenate([xx, x[m:]])


def _is_actual(report: dict[str, Any]) -> bool:
    from .review_hil import is_hil

    return is_hil(report)


def _style(report: dict[str, Any], other: dict[str, Any] | None) -> tuple[dict, dict]:
    """Line styles of (this run, the other): actual solid, simulated dashed (Fig. 5)."""
    mine, theirs = {"ls": "-", "color": "C0"}, {"ls": "--", "color": "C3"}
    if other is not None and _is_actual(other) and not _is_actual(report):
        mine, theirs = {"ls": "--", "color": "C0"}, {"ls": "-", "color": "C3"}
    return mine, theirs


def _label(report: dict[str, Any], name: str) -> str:
    kind = "actual (HIL)" if _is_actual(report) else "simulated"
    return f"{kind}: {Path(name).name}"


def _criteria(run: dict[str, str]) -> list[dict[str, Any]]:
    """The scenario's criteria as the run metadata holds them (``resolved.criteria[i].*``)."""
    import json

    out: dict[int, dict[str, Any]] = {}
    for k, v in run.items():
        if not k.startswith("resolved.criteria["):
            continue
        i, _, key = k[len("resolved.criteria["):].partition("].")
        try:
            value = json.loads(v)
        except ValueError:
            value = v
        out.setdefault(int(i), {})[key] = value
    return [out[i] for i in sorted(out)]


def recovery_marks(report: dict[str, Any], plant: ChannelData, run: dict[str, str]
                   ) -> list[dict[str, Any]]:
    """Per disturbance that ends: the window its recovery is judged on (end to the next
    start, or the end of the log), the band's centre per angle (the equilibrium, or with
    ``band_around = "rest"`` the mean over criteria.REST_WINDOW_S before the start), the
    band's half-width and the deadline (None when no recovery criterion names it; the
    review's band then, as ``review`` reports it)."""
    from ..criteria import REST_WINDOW_S

    recov = [c for c in _criteria(run) if c.get("kind") == "recovery"]
    dist = report["disturbances"]
    eq = {a: v for a, v in report["equilibrium_deg"].items() if v is not None}
    end_log = plant.t_ns[-1] * 1e-9
    out = []
    for d in dist:
        if d["end_s"] is None:
            continue
        later = [o["start_s"] for o in dist if o is not d and o["start_s"] >= d["end_s"]]
        nxt = min(later) if later else None
        crit = next((c for c in recov if c.get("after") in (None, "", d["label"])), None)
        deadline = None
        band, around = report["band_deg"], "equilibrium"
        if crit is not None:
            band = float(crit.get("band_deg", band))
            around = str(crit.get("band_around", "equilibrium"))
            deadline = d["end_s"] + float(crit.get("limit_s", math.inf))
            if crit.get("or_next_disturbance") and nxt is not None:
                deadline = min(deadline, nxt)
            deadline = deadline if math.isfinite(deadline) else None
        centre = dict(eq)
        if around == "rest":
            i0, i1 = np.searchsorted(plant.t_ns, [round((d["start_s"] - REST_WINDOW_S) * 1e9),
                                                  round(d["start_s"] * 1e9)])
            if i1 > i0:
                centre = {a: float(np.degrees(np.nanmean(plant.outputs[a][i0:i1])))
                          for a in eq}
        out.append({"label": d["label"], "from_s": d["end_s"],
                    "to_s": nxt if nxt is not None else end_log, "band_deg": band,
                    "around": around, "centre_deg": centre, "deadline_s": deadline})
    return out


def torque_limits(run: dict[str, str]) -> list[tuple[str, float]]:
    """(signal, limit N·m) of each peak_torque criterion in the run metadata; a log written
    before the criteria recorded their signal gets the rigs' default (``Rig.criteria_defaults``,
    the leg's ``plant.tau_knee``)."""
    default = _default_torque_signal()
    return [(str(c.get("signal", default)), float(c["limit_nm"]))
            for c in _criteria(run) if c.get("kind") == "peak_torque" and "limit_nm" in c
            and c.get("signal", default) is not None]


def _default_torque_signal() -> str | None:
    """The peak_torque signal a registered rig's scenarios leave out (its criteria default)."""
    from ..rig import registered

    for rig in registered().values():
        signal = rig.criteria_defaults.get("peak_torque", {}).get("signal")
        if signal:
            return str(signal)
    return None


def plot(path: str, report: dict[str, Any], plant: ChannelData, log, other: ChannelData | None,
         other_name: str | None) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(path)
    if not out.parent.exists():
        raise InputError(f"--plot: the directory {out.parent} does not exist")
    fig = figure(plt, report, plant, log, other, other_name)
    try:
        fig.savefig(out, dpi=120)
    except OSError as e:
        raise InputError(f"--plot: cannot write {out}: {e.strerror or e}") from None
    finally:
        plt.close(fig)
    return str(out)


def figure(plt, report: dict[str, Any], plant: ChannelData, log, other: ChannelData | None,
           other_name: str | None):
    """The figure :func:`plot` saves (the caller closes it)."""
    from .review import extensions

    for name, ext in extensions():  # a rig's own figure for its part of the report
        if report.get(name) is not None and hasattr(ext, "figure"):
            return ext.figure(plt, report, plant)
    return _leg(plt, report, plant, other, other_name, log.data.metadata.get("run", {}))


def _outside_legend(ax, **kw) -> None:
    """A legend right of the axes, where it covers no trace."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=7,
                  borderaxespad=0.0, **kw)


def _legend_above(ax) -> None:
    """A one-row legend just above the axes (a 2×2 figure has no room at the right)."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, loc="lower left", bbox_to_anchor=(0.0, 1.0), fontsize=8,
                  ncol=len(handles), borderaxespad=0.2, frameon=False)


def _leg(plt, report, plant: ChannelData, other: ChannelData | None, other_name: str | None,
         run: dict[str, str]):
    from .review import torque_names

    fig, axes = plt.subplots(4, 1, figsize=(12.5, 9.5), sharex=True,
                             gridspec_kw={"height_ratios": [1, 1, 1.1, 0.9]})
    ax_th, ax_dev, ax_tau = axes[:2], axes[2], axes[3]
    other_report = None
    if other is not None:
        # the other run's kind (HIL or not) is in its own metadata, kept in the compare block
        other_report = {"plant": report.get("against", {}).get("plant"),
                        "realtime": report.get("against", {}).get("realtime")}
    mine, theirs = _style(report, other_report)
    runs = [(plant, mine, _label(report, report["log"]))]
    if other is not None:
        runs.append((other, theirs, _label(other_report, other_name or "other")))
        # the solid (actual) line on top: the dashed one's gaps then show it through
        runs.sort(key=lambda r: r[1]["ls"] == "-")
    tau = torque_names(plant)
    span = slice(None)
    for ch, style, label in runs:
        if ch is not plant:  # only this run's span: the y axes then fit what is shown
            span = slice(int(np.searchsorted(ch.t_ns, plant.t_ns[0], "left")),
                         int(np.searchsorted(ch.t_ns, plant.t_ns[-1], "right")))
        t = ch.t_ns[span] * 1e-9
        for ax, name in zip(ax_th, ("theta1", "theta2")):
            ax.plot(*_envelope(t, np.degrees(ch.outputs[name][span])), lw=0.9, label=label,
                    **style)
        for n in tau[:1]:
            if n in ch.inputs:
                ax_tau.plot(*_envelope(t, ch.inputs[n][span]), lw=0.9, label=label, **style)
        span = slice(None)
    eq = report["equilibrium_deg"]
    for ax, name in zip(ax_th, ("theta1", "theta2")):
        if eq.get(name) is not None:
            ax.axhline(eq[name], color="0.5", lw=0.6, ls=":", label="equilibrium")
    end = plant.t_ns[-1] * 1e-9
    ax_tau.set_xlim(plant.t_ns[0] * 1e-9, end)  # this run's span, whatever the other's
    for i, d in enumerate(report["disturbances"]):
        for ax in axes:
            ax.axvspan(d["start_s"], d["end_s"] if d["end_s"] is not None else end,
                       color="orange", alpha=0.25, lw=0, label="disturbance" if i == 0 else None)
        if len(report["disturbances"]) <= 12:  # more labels than that only overprint
            axes[0].annotate(d["label"], (d["start_s"], 1.0),
                             xycoords=("data", "axes fraction"), fontsize=7, va="bottom",
                             ha="left")
    _recovery(ax_th, ax_dev, report, plant, run)
    for sig, lim in torque_limits(run):
        for sign in (1, -1):
            ax_tau.axhline(sign * lim, color="k", lw=0.8, ls="-.",
                           label=f"limit ±{lim:g} N·m ({sig})" if sign > 0 else None)
    ax_th[0].set_ylabel("θ1 (deg)")
    ax_th[1].set_ylabel("θ2 (deg)")
    ax_tau.set_ylabel(f"{tau[0] if tau else 'torque'} (N·m)")
    ax_tau.set_xlabel("scenario time (s)")
    angles = report.get("against", {}).get("angles")
    if angles:
        ax_th[0].set_title(f"angles compared: {angles}", fontsize=8, loc="right")
    for ax in axes:
        ax.grid(True, lw=0.3)
        _outside_legend(ax)
    title = report.get("scenario_name") or Path(report["log"]).name
    fig.suptitle(f"{title}: {report['outcome']}", y=0.995)
    fig.tight_layout()
    return fig


def _recovery(ax_th, ax_dev, report, plant: ChannelData, run: dict[str, str]) -> None:
    """The recovery band on θ1 and θ2 over each judged window, the deadlines, and |θ − band
    centre| on a log scale, where a 0.1° band and a 12° swing both show."""
    marks = recovery_marks(report, plant, run)
    t = plant.t_ns * 1e-9
    drawn = False  # a deadline line (labelled once)
    for j, m in enumerate(marks):
        first = j == 0
        for ax, a in zip(ax_th, ("theta1", "theta2")):
            c = m["centre_deg"].get(a)
            if c is not None:
                ax.fill_between([m["from_s"], m["to_s"]], c - m["band_deg"], c + m["band_deg"],
                                color="green", alpha=0.35, lw=0,
                                label=f"recovery band ±{m['band_deg']:g}° ({m['around']})"
                                if first else None)
        i0, i1 = np.searchsorted(plant.t_ns, [round(m["from_s"] * 1e9), round(m["to_s"] * 1e9)],
                                 side="left")
        for a, sym, color in (("theta1", "θ1", "C2"), ("theta2", "θ2", "C4")):
            c = m["centre_deg"].get(a)
            if c is None or i1 <= i0:
                continue
            with np.errstate(invalid="ignore", over="ignore"):
                dev = np.abs(np.degrees(plant.outputs[a][i0:i1]) - c)
            ax_dev.plot(*_envelope(t[i0:i1], np.maximum(dev, 1e-9)), lw=0.8, color=color,
                        label=f"|{sym} − band centre|" if first else None)
        ax_dev.hlines(m["band_deg"], m["from_s"], m["to_s"], color="green", lw=1.2,
                      label="band" if first else None)
        if m["deadline_s"] is not None and m["deadline_s"] <= t[-1]:
            for ax in (*ax_th, ax_dev):  # black: red is the other run's trace
                ax.axvline(m["deadline_s"], color="k", lw=0.9, ls=(0, (5, 3)),
                           label="recovery deadline" if not drawn else None)
            drawn = True
    ax_dev.set_yscale("log")
    if marks:  # down to a hundredth of the band: below that is encoder quantisation
        ax_dev.set_ylim(bottom=min(m["band_deg"] for m in marks) * 1e-2)
    ax_dev.set_ylabel("deviation (deg, log)")
    if not marks:
        ax_dev.text(0.5, 0.5, "no disturbance that ends: no recovery judged",
                    transform=ax_dev.transAxes, ha="center", va="center", fontsize=8)


envelope, legend_above = _envelope, _legend_above  # for the rigs' figures
