"""``review --plot PNG``: θ1 and θ2 in degrees and the knee torque against time, with the
disturbance windows shaded; with ``--against`` the second run overlaid (paper Fig. 5:
simulated dashed, actual solid). Biped logs get θ, u, the limit cycle projected on
(θ1, ω1, ω3) (paper Fig. 3) and the Poincaré sequence ω1⁻ instead.

Long logs are drawn through a min/max envelope per horizontal bin, so an hour at 1 kHz
plots in about a second and keeps every peak.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError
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
    return report.get("realtime") is not None or str(report.get("plant") or "").startswith(
        "serial:")


def _style(report: dict[str, Any], other: dict[str, Any] | None) -> tuple[dict, dict]:
    """Line styles of (this run, the other): actual solid, simulated dashed (Fig. 5)."""
    mine, theirs = {"ls": "-", "color": "C0"}, {"ls": "--", "color": "C3"}
    if other is not None and _is_actual(other) and not _is_actual(report):
        mine, theirs = {"ls": "--", "color": "C0"}, {"ls": "-", "color": "C3"}
    return mine, theirs


def _label(report: dict[str, Any], name: str) -> str:
    kind = "actual (HIL)" if _is_actual(report) else "simulated"
    return f"{kind}: {Path(name).name}"


def plot(path: str, report: dict[str, Any], plant: ChannelData, log, other: ChannelData | None,
         other_name: str | None) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(path)
    if not out.parent.exists():
        raise InputError(f"--plot: the directory {out.parent} does not exist")
    if report.get("biped"):
        fig = _biped(plt, report, plant)
    else:
        fig = _leg(plt, report, plant, other, other_name)
    try:
        fig.savefig(out, dpi=120)
    except OSError as e:
        raise InputError(f"--plot: cannot write {out}: {e.strerror or e}") from None
    finally:
        plt.close(fig)
    return str(out)


def _leg(plt, report, plant: ChannelData, other: ChannelData | None, other_name: str | None):
    from .review import torque_names

    fig, axes = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True)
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
        for ax, name in zip(axes[:2], ("theta1", "theta2")):
            ax.plot(*_envelope(t, np.degrees(ch.outputs[name][span])), lw=0.9, label=label,
                    **style)
        for n in tau[:1]:
            if n in ch.inputs:
                axes[2].plot(*_envelope(t, ch.inputs[n][span]), lw=0.9, label=label, **style)
        span = slice(None)
    eq = report["equilibrium_deg"]
    for ax, name in zip(axes[:2], ("theta1", "theta2")):
        if eq.get(name) is not None:
            ax.axhline(eq[name], color="0.5", lw=0.6, ls=":")
    end = plant.t_ns[-1] * 1e-9
    axes[2].set_xlim(plant.t_ns[0] * 1e-9, end)  # this run's span, whatever the other's
    for i, d in enumerate(report["disturbances"]):
        for ax in axes:
            ax.axvspan(d["start_s"], d["end_s"] if d["end_s"] is not None else end,
                       color="orange", alpha=0.25, lw=0,
                       label="disturbance" if i == 0 and ax is axes[0] else None)
        if len(report["disturbances"]) <= 12:  # more labels than that only overprint
            axes[0].annotate(d["label"], (d["start_s"], 1.0),
                             xycoords=("data", "axes fraction"), fontsize=7, va="bottom",
                             ha="left")
    axes[0].set_ylabel("θ1 (deg)")
    axes[1].set_ylabel("θ2 (deg)")
    axes[2].set_ylabel(f"{tau[0] if tau else 'torque'} (N·m)")
    axes[2].set_xlabel("scenario time (s)")
    for ax in axes:
        ax.grid(True, lw=0.3)
    axes[0].legend(loc="best", fontsize=8)
    title = report.get("scenario_name") or Path(report["log"]).name
    fig.suptitle(f"{title}: {report['outcome']}", y=0.995)
    fig.tight_layout()
    return fig


def _biped(plt, report, plant: ChannelData):
    b = report["biped"]
    t = plant.t_ns * 1e-9
    fig = plt.figure(figsize=(12, 8))
    ax_th = fig.add_subplot(2, 2, 1)
    for n in ("theta1", "theta2", "theta3"):
        if n in plant.outputs:
            ax_th.plot(*_envelope(t, plant.outputs[n]), lw=0.8, label=n)
    ax_th.set_ylabel("θ (rad)")
    ax_th.legend(fontsize=8)
    ax_u = fig.add_subplot(2, 2, 3, sharex=ax_th)
    for n in ("u1", "u2"):
        if n in plant.inputs:
            ax_u.plot(*_envelope(t, plant.inputs[n]), lw=0.8, label=n)
    ax_u.set_ylabel("u (N·m)")
    ax_u.set_xlabel("time (s)")
    ax_u.legend(fontsize=8)
    for ax in (ax_th, ax_u):
        for ti in b["impact_times_s"]:
            ax.axvline(ti, color="0.7", lw=0.4)
        ax.grid(True, lw=0.3)
    ax_lc = fig.add_subplot(2, 2, 2, projection="3d")
    o = plant.outputs
    if all(n in o for n in ("theta1", "omega1", "omega3")):
        # the last few steps: on a converged gait, the limit cycle (paper Fig. 3)
        times = b["impact_times_s"]
        i0 = int(np.searchsorted(plant.t_ns, times[-4] * 1e9)) if len(times) > 4 else 0
        ax_lc.plot(o["theta1"][i0:], o["omega1"][i0:], o["omega3"][i0:], lw=0.8)
    ax_lc.set_xlabel("θ1")
    ax_lc.set_ylabel("ω1")
    ax_lc.set_zlabel("ω3")
    ax_lc.set_title("limit cycle, last steps", fontsize=9)
    ax_p = fig.add_subplot(2, 2, 4)
    w = np.array([np.nan if x is None else x for x in b["omega1_minus"]], float)
    ax_p.plot(np.arange(1, len(w) + 1), w, "o-", ms=3)
    fp = b["convergence"]["fixed_point"]
    if fp is not None:
        ax_p.axhline(fp, color="0.5", ls=":", label=f"ω* ≈ {fp:.4f}")
        ax_p.legend(fontsize=8)
    ax_p.set_xlabel("impact k")
    ax_p.set_ylabel("ω1⁻ (rad/s)")
    ax_p.set_title(b["convergence"]["verdict"], fontsize=8)
    ax_p.grid(True, lw=0.3)
    fig.tight_layout()
    return fig
